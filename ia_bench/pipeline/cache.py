"""Stage outputs in a content-addressed cache: one folder per exact config that makes them.

A sweep over encoder variants collects the dataset once and trains each encoder once. A
folder is written under an exclusive file lock, so parallel jobs that want the same entry
wait for the one that builds it; each stage's own completeness check (the dataset's
manifest, the encoder's checkpoint history) tells a finished entry from a partial one.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator


def cache_root(configured: str | None) -> Path:
    return Path(configured) if configured else Path.cwd() / ".ia_bench_cache"


def key(config: Any) -> str:
    """16 hex digits of the sha256 of the config (JSON, sorted keys)."""
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()[:16]


@contextmanager
def locked(folder: Path) -> Iterator[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / ".lock", "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield folder
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)
