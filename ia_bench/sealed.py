"""Sealed files: every file the cache serves is verified before it is used.

A sealed file is written under a temporary name, its sha256 recorded beside it in
``<name>.sha256``, and renamed into place; every read checks its bytes against the record,
so that a corrupt, truncated or replaced file is a :class:`CorruptFile` naming it, never a
result. While a file is being replaced the record lists the previous digest too: a job
killed between the two renames leaves a file that still verifies (the old one or the new).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

SUFFIX = ".sha256"
_HASHED: dict[tuple, str] = {}  # a file's identity (see sha256) -> its digest, as this process hashed it


class CorruptFile(RuntimeError):
    """A cache file that does not match its recorded digest, or has none; the message names it."""


def identity(path: Path) -> tuple:
    """What tells a file from the one that was at ``path`` before it was replaced or written."""
    stat = path.stat()
    return str(path.resolve()), stat.st_ino, stat.st_size, stat.st_mtime_ns, stat.st_ctime_ns


def sha256(path: Path) -> str:
    """``path``'s sha256, hashed again only if the file was replaced or written since this
    process last hashed it (a dataset's shards are read every epoch)."""
    key = identity(path)
    if key not in _HASHED:
        _HASHED[key] = _digest(path)
    return _HASHED[key]


def _digest(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def record(path: Path) -> Path:
    return path.with_name(path.name + SUFFIX)


def _write_record(path: Path, digests: list[str]) -> None:
    tmp = record(path).with_name(record(path).name + ".tmp")
    tmp.write_text("\n".join(digests) + "\n")
    os.replace(tmp, record(path))


def _recorded(path: Path) -> list[str]:
    return record(path).read_text().split() if record(path).is_file() else []


def write(path: Path, writer: Callable[[Path], Any]) -> Path:
    """``writer(tmp)`` writes the file's content to ``tmp``; it is then sealed at ``path``."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    writer(tmp)
    new = sha256(tmp)
    previous = [sha256(path)] if path.is_file() and sha256(path) in _recorded(path) else []
    _write_record(path, [*previous, new])  # either file verifies until the rename...
    os.replace(tmp, path)
    _write_record(path, [new])  # ...then only the new one
    return path


def seal(path: Path) -> Path:
    """Record the digest of a file already in place (one written by another library)."""
    _write_record(Path(path), [sha256(Path(path))])
    return Path(path)


def is_sealed(path: Path) -> bool:
    """Whether ``path`` exists with a record (a finished write); not yet whether it verifies."""
    return Path(path).is_file() and record(Path(path)).is_file()


def verify(path: Path) -> Path:
    """``path``, or a :class:`CorruptFile` saying why it cannot be used."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    digests = _recorded(path)
    if not digests:
        raise CorruptFile(
            f"{path}: no digest ({record(path).name}): written before ia_bench sealed its cache files, or "
            f"by something else; delete {path.parent} to rebuild it"
        )
    if sha256(path) not in digests:
        raise CorruptFile(
            f"{path}: its bytes do not match the digest written with it (corrupt, truncated or replaced); "
            f"delete {path.parent} to rebuild it"
        )
    return path


def save_torch(obj: Any, path: Path) -> Path:
    return write(path, lambda tmp: torch.save(obj, tmp))


def load_torch(path: Path, mmap: bool = False) -> Any:
    """A sealed torch file, verified, on the CPU (``mmap``: its tensors left on disk)."""
    return torch.load(verify(path), map_location="cpu", weights_only=False, mmap=mmap)
