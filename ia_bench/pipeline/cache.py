"""Stage outputs in a content-addressed cache: one folder per exact config that makes them.

A sweep over encoder variants collects the dataset once and trains each encoder once. A
folder is written under an exclusive file lock, so parallel jobs that want the same entry
wait for the one that builds it; each stage's own completeness check (the dataset's
verified manifest, the encoder's ``outputs/``, the agent's checkpoint, the evaluation's records
file) tells a finished entry from a partial one. Whether a job found its entry finished is
said in its log and as its MLflow tag ``cache_<stage>``: ``hit``, ``resumed``, ``built``,
``remeasured`` or ``repaired``.
The entries the world makes are keyed by its behaviour version too, and those made from
rendered pixels by the camera's rendering version (:func:`world_key`).
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import mlflow

from ia_bench.camera import RENDERING_VERSION
from ia_bench.sim import BEHAVIOUR_VERSION


def cache_root(configured: str | None) -> Path:
    return Path(configured) if configured else Path.cwd() / ".ia_bench_cache"


def key(config: Any) -> str:
    """16 hex digits of the sha256 of the config (JSON, sorted keys)."""
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()[:16]


def world_key(config: Any, rendered: bool = False) -> str:
    """:func:`key` of ``config`` and the world's :data:`BEHAVIOUR_VERSION`: for what the world's
    behaviour makes (a dataset, an agent, an evaluation's records), which a change of
    behaviour must not read back; and, where it is made from ``rendered`` pixels, the camera's
    :data:`RENDERING_VERSION` (entries of the world alone, such as an oracle agent, keep
    their keys across camera changes)."""
    versions = {"world_behaviour": BEHAVIOUR_VERSION, **({"rendering": RENDERING_VERSION} if rendered else {})}
    return key({**versions, "config": config})


@contextmanager
def locked(folder: Path) -> Iterator[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / ".lock", "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield folder
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def announce(stage: str, folder: Path, done: bool, started: bool = False, stale: str = "", repaired: str = "") -> None:
    """Say whether ``stage`` found its entry ``done`` in the cache, or ``started`` (a killed
    job's: it resumes), or builds it; ``stale``: why an entry built before is measured again
    (its measures are of other data); ``repaired``: what of a finished entry was damaged and
    is made again."""
    status = "hit" if done else "remeasured" if stale else "repaired" if repaired else "resumed" if started else "built"
    said = {
        "hit": "from the cache",
        "remeasured": f"measured again ({stale})",
        "repaired": f"repaired ({repaired})",
        "resumed": "resumed from its last checkpoint",
        "built": "not cached: building",
    }[status]
    print(f"ia_bench: {stage}: {folder.parent.name} {folder.name} {said}", file=sys.stderr, flush=True)
    mlflow.set_tag(f"cache_{stage}", status)
