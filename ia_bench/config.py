"""The plumbing every room's specs share: a config error that names its field, a typed
``from_dict`` that refuses unknown keys and values of the wrong type, the keys of cached
results, and the project's config presets (``conf/<group>/<name>.yaml``).

It sits below every room (sim, camera, affordance, rl, evaluation, pipeline), so that each
validates its own spec the same way without borrowing another room's module.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import yaml


class ConfigError(ValueError):
    """A bad configuration value; the message names the field."""


def spec_from_dict(cls, data: dict[str, Any], where: str):
    """Build dataclass ``cls`` from ``data``, rejecting unknown keys by name and values of the
    wrong type for a scalar field (``rl.lr=abc``) by field, before ``validate`` compares them."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown field(s) {unknown}; known fields: {sorted(fields)}")
    obj = cls(**{name: _typed(value, fields[name].type, f"{where}.{name}") for name, value in data.items()})
    obj.validate(where)
    return obj


def identity_fields(spec, later: tuple[str, ...]) -> dict[str, Any]:
    """Dataclass ``spec`` as the dict that keys what it makes (a cache key, a checkpoint's
    signature), the ``later`` fields (added after results were keyed) only where they differ
    from their defaults: a new field leaves the keys of everything made before it unchanged."""
    default = {f.name: f.default for f in dataclasses.fields(spec)}
    return {k: v for k, v in dataclasses.asdict(spec).items() if k not in later or v != default[k]}


SCALARS = {"int": int, "float": float, "bool": bool, "str": str}  # the field annotations _typed checks


def _typed(value: Any, annotation: str, where: str) -> Any:
    """``value`` as the scalar type ``annotation`` names (an int for a float field, an integral
    float for an int one, as YAML and the command line write them); other annotations as is."""
    if annotation not in SCALARS:
        return value
    number = isinstance(value, int | float) and not isinstance(value, bool)
    if annotation == "float" and number:
        return float(value)
    if annotation == "int" and number and float(value).is_integer():
        return int(value)
    if type(value) is SCALARS[annotation]:  # bool, str
        return value
    raise ConfigError(f"{where}: expected {'an' if annotation == 'int' else 'a'} {annotation}, got {value!r}")


def check_field(condition: bool, where: str, name: str, message: str) -> None:
    if not condition:
        raise ConfigError(f"{where}.{name}: {message}")


def conf_dir() -> Path:
    """The project's ``conf/`` folder (next to the package in a checkout or editable install)."""
    return Path(__file__).resolve().parents[1] / "conf"


def preset(group: str, name: str) -> dict[str, Any]:
    """Read preset ``name`` of config group ``group`` (``conf/<group>/<name>.yaml``)."""
    folder = conf_dir() / group
    path = folder / f"{name}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in folder.glob("*.yaml"))
        raise ConfigError(f"{group}: unknown preset {name!r}; known presets: {known}")
    return yaml.safe_load(path.read_text()) or {}
