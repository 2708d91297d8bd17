"""The house's rules that code review would otherwise have to catch (docs/architecture.md)."""

from __future__ import annotations

import re

from test_app import ROOT


def test_imports_only_go_downward_from_rl():
    """No module of the RL phase imports the evaluation (docs/architecture.md's rule)."""
    offenders = [p.name for p in (ROOT / "ia_bench" / "rl").glob("*.py") if re.search(r"^from ia_bench\.evaluation|^import ia_bench\.evaluation",
                                                                                      p.read_text(), flags=re.MULTILINE)]
    assert offenders == []
