"""One source of each default: the world's and the RL phase's are their specs' (``WorldSpec``
with its ``RewardSpec``, ``AgentSpec``), given to Hydra as the config ``specs`` that
``conf/config.yaml`` composes first; the YAML files then hold only what the app, a group or a
scale changes (``tests/test_architecture.py`` fails on a value written twice)."""

from __future__ import annotations

from dataclasses import asdict

from hydra.core.config_store import ConfigStore

from ia_bench.rl.spec import AgentSpec
from ia_bench.sim.spec import WorldSpec

SPECS = {"world": WorldSpec, "rl": AgentSpec}  # config node -> the spec that holds its defaults


def defaults() -> dict:
    return {node: asdict(spec()) for node, spec in SPECS.items()}


ConfigStore.instance().store(name="specs", node=defaults())
