"""The house's rules that code review would otherwise have to catch (docs/architecture.md)."""

from __future__ import annotations

import re

from omegaconf import OmegaConf
from test_app import ROOT

from ia_bench.pipeline import schema


def test_imports_only_go_downward_from_rl():
    """No module of the RL phase imports the evaluation (docs/architecture.md's rule)."""
    offenders = [
        p.name
        for p in (ROOT / "ia_bench" / "rl").glob("*.py")
        if re.search(r"^from ia_bench\.evaluation|^import ia_bench\.evaluation", p.read_text(), flags=re.MULTILINE)
    ]
    assert offenders == []


def _overrides(node: dict, defaults: dict, where: str) -> list[str]:
    """What of ``node`` is not an override of ``defaults``: a key no spec holds, or a value equal to the spec's."""
    wrong = []
    for key, value in node.items():
        if key not in defaults:
            wrong.append(f"{where}.{key}: no such spec field")
        elif isinstance(value, dict) and isinstance(defaults[key], dict):
            wrong += _overrides(value, defaults[key], f"{where}.{key}")
        elif value == defaults[key] or (isinstance(defaults[key], tuple) and list(defaults[key]) == value):
            wrong.append(f"{where}.{key}: {value!r} is the spec's default, written twice")
    return wrong


def test_one_source_of_each_default():
    """The world's and the RL phase's defaults are their specs'; a config file (the app's, a group's,
    a scale's) may only change them."""
    defaults = schema.defaults()
    wrong = []
    for path in sorted((ROOT / "conf").rglob("*.yaml")):
        raw = OmegaConf.to_container(OmegaConf.load(path)) or {}
        header = path.read_text().splitlines()[0]
        package = header.removeprefix("# @package ").strip() if header.startswith("# @package") else ""
        where = str(path.relative_to(ROOT))
        if path.parent.name == "conf" or package == "_global_":  # rooted at the config's top
            nodes = {node: raw.get(node) or {} for node in defaults}
        else:  # a group's file, rooted at its package (world.reward for the reward group)
            nodes = (
                {package: raw}
                if package in defaults
                else {"world": {"reward": raw}}
                if package == "world.reward"
                else {}
            )
        for node, values in nodes.items():
            wrong += _overrides(values, defaults[node], f"{where}: {node}")
    assert wrong == []
