"""The house's rules that code review would otherwise have to catch (docs/architecture.md)."""

from __future__ import annotations

import ast
from pathlib import Path

from omegaconf import OmegaConf
from test_app import ROOT

from ia_bench.pipeline import schema

# docs/architecture.md's import rule, bottom first: a module imports only from its own room and those below
LAYERS = (
    ("vocab", "sealed", "config", "precision", "clock"),
    ("sim",),
    ("camera",),
    ("env",),
    ("affordance",),
    ("rl",),
    ("evaluation",),
    ("pipeline",),
    ("report", "bench"),
)
RANK = {room: rank for rank, rooms in enumerate(LAYERS) for room in rooms}


def _imports(path: Path) -> list[str]:
    """The modules ``path`` imports, ``from ia_bench import x`` as ``ia_bench.x``."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found += [f"{node.module}.{a.name}" for a in node.names] if node.module == "ia_bench" else [node.module]
        elif isinstance(node, ast.Import):
            found += [a.name for a in node.names]
    return found


def test_imports_only_go_downward():
    """Every room imports only from itself and the rooms below it; the supervised phase never
    builds an env; Hydra and MLflow stay in the pipeline (the report reads MLflow through it)."""
    wrong = []
    for path in sorted((ROOT / "ia_bench").rglob("*.py")):
        room = path.relative_to(ROOT / "ia_bench").parts[0].removesuffix(".py")
        if room in ("__init__", "__main__"):
            continue
        for module in _imports(path):
            top, _, rest = module.partition(".")
            theirs = rest.split(".")[0]
            if top == "ia_bench" and RANK.get(theirs, -1) > RANK[room]:
                wrong.append(f"{path.name}: {module} (from {room}, above it)")
            if top == "ia_bench" and room == "affordance" and theirs == "env":
                wrong.append(f"{path.name}: {module} (the supervised phase builds no env)")
            if top in ("hydra", "mlflow") and room != "pipeline":
                wrong.append(f"{path.name}: {module} (outside the pipeline)")
    assert wrong == []
    assert set(RANK) >= {p.stem if p.is_file() else p.name for p in (ROOT / "ia_bench").iterdir()} - {
        "__init__",
        "__main__",
        "__pycache__",
    }  # every room is placed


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
