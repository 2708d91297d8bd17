"""Stages of a job: each validated up front (``plan``), then run inside the job's MLflow run.

Each stage's output lives in the cache under a key of exactly the config that makes it: the
dataset (towns, camera, sizes, seed), the encoder (dataset, variant, training), the agent
(encoder, world and reward, camera, action set, agent, actors, seed).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

from hydra import compose, initialize_config_dir
from omegaconf import DictConfig, OmegaConf

from ia_bench.affordance.encoder import STATE_GRID
from ia_bench.affordance.model import EncoderVariant
from ia_bench.affordance.train import CHECKPOINT, TrainSpec
from ia_bench.camera.spec import CameraSpec
from ia_bench.config import ConfigError, conf_dir
from ia_bench.env import EnvSpec
from ia_bench.evaluation.suites import load_suite
from ia_bench.pipeline import cache
from ia_bench.pipeline.drive import drive, scenario_indices
from ia_bench.pipeline.evaluate import EvaluationPlan, evaluate_stage, plan_evaluation
from ia_bench.pipeline.reinforce import train_stage
from ia_bench.pipeline.supervised import collect_spec, collect_stage, pretrain_stage
from ia_bench.rl import inputs
from ia_bench.rl.actions import ActionSet
from ia_bench.rl.spec import ActorConfig, AgentSpec, ApexSpec
from ia_bench.sim.spec import TownSpec, TrafficSpec, WorldSpec, town_spec
from ia_bench.sim.town import build_town
from ia_bench.vocab import CAMERA_TORSOS

KNOWN_STAGES = ("drive", "collect", "pretrain", "train", "evaluate")


@dataclass
class Stage:
    name: str
    run: Callable[[], dict[str, float]]


def _container(node) -> dict:
    return OmegaConf.to_container(node, resolve=True)


def plan(cfg: DictConfig) -> list[Stage]:
    """Validate the config for the asked stages and return them, ready to run in order."""
    if isinstance(cfg.seed, bool) or not isinstance(cfg.seed, int) or cfg.seed < 0:
        raise ConfigError(f"seed: must be an integer >= 0, got {cfg.seed!r}")
    unknown = [s for s in cfg.stages if s not in KNOWN_STAGES]
    if unknown:
        raise ConfigError(f"stages: unknown stage(s) {unknown}; known: {list(KNOWN_STAGES)}")
    town, traffic = TownSpec.from_dict(_container(cfg.town)), TrafficSpec.from_dict(_container(cfg.traffic))
    world, camera = WorldSpec.from_dict(_container(cfg.world)), CameraSpec.from_dict(_container(cfg.camera))
    stages = []
    if "drive" in cfg.stages:
        suite = load_suite(town.name)
        suite.validate(build_town(town), f"the suite of {town.name}")
        indices = scenario_indices(cfg, suite)
        env = EnvSpec(town, traffic, world, camera)
        stages.append(Stage("drive", lambda: drive(cfg, env, suite, indices)))
    if any(s in cfg.stages for s in ("collect", "pretrain", "train", "evaluate")):
        stages += _supervised_and_rl(cfg, camera)
    return stages


def _supervised_and_rl(cfg: DictConfig, camera: CameraSpec) -> list[Stage]:
    root, stages = cache.cache_root(cfg.cache_dir), []
    datasets = {
        name: (spec, root / "dataset" / cache.world_key(spec.as_dict(), rendered=True))
        for name, spec in (("dataset", collect_spec(cfg)), ("test_dataset", collect_spec(cfg, test=True)))
        if spec is not None
    }
    data_folder = datasets["dataset"][1]
    test_folder = datasets["test_dataset"][1] if "test_dataset" in datasets else None
    if "collect" in cfg.stages:
        stages.append(Stage("collect", lambda: collect_stage(datasets, int(cfg.dataset.workers))))
    variant = EncoderVariant.from_dict(_container(cfg.encoder))
    spec = TrainSpec.from_dict(_container(cfg.pretrain))
    encoder_folder = (
        root
        / "encoder"
        / cache.key([data_folder.name, variant.trained_by(), spec.trained_by(variant), camera.resolution])
    )
    if "pretrain" in cfg.stages and not variant.supervised:
        print(
            f"ia_bench: pretrain: skipped, encoder={variant.name} has no supervised phase "
            f"(RL reads {variant.rl_torso})",
            file=sys.stderr,
        )
    elif "pretrain" in cfg.stages:
        missing = [folder.name for _, folder in datasets.values() if not (folder / "manifest.json").is_file()]
        if "collect" not in cfg.stages and missing:
            raise ConfigError(f"pretrain: the dataset(s) {missing} are not collected yet; add 'collect' to stages")
        stages.append(
            Stage(
                "pretrain",
                lambda: pretrain_stage(data_folder, test_folder, encoder_folder, camera.resolution, variant, spec),
            )
        )
    actor_config = rl_config(cfg, encoder_folder / CHECKPOINT if variant.supervised else None, variant.rl_torso)
    # no dataset behind the other torsos
    encoder_key = encoder_folder.name if variant.supervised else _torso_key(variant)
    agent_folder = (
        root
        / "agent"
        / cache.world_key(agent_key(actor_config, encoder_key), rendered=variant.rl_torso in CAMERA_TORSOS)
    )
    if "train" in cfg.stages:
        if variant.supervised and "pretrain" not in cfg.stages and not (encoder_folder / CHECKPOINT).is_file():
            raise ConfigError(
                f"train: the encoder {encoder_folder.name} ({variant.name}) is not trained yet; "
                "add 'pretrain' to stages"
            )
        stages.append(Stage("train", lambda: train_stage(actor_config, agent_folder, data_folder)))
    if "evaluate" in cfg.stages:
        evaluation = plan_evaluation(cfg, agent_folder, actor_config.env if "train" in cfg.stages else None)
        stages.append(Stage("evaluate", lambda: evaluate_stage(evaluation)))
    return stages


def composed_config(overrides: list[str]) -> DictConfig:
    """The app's config composed with ``overrides``, as a job sees it (for benchmarks and tools
    outside a Hydra job)."""
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        return compose("config", overrides=list(overrides))


def composed_rl_config(overrides: list[str], encoder: Path | None) -> ActorConfig:
    """The train stage's ActorConfig of the app's config composed with ``overrides``, reading
    ``encoder``."""
    cfg = composed_config(overrides)
    return rl_config(cfg, encoder, EncoderVariant.from_dict(_container(cfg.encoder)).rl_torso)


def agent_evaluation(agent: Path, overrides: list[str]) -> tuple[DictConfig, EvaluationPlan]:
    """The evaluate stage's config and plan for the trained agent in ``agent`` alone, the app's
    config composed with ``overrides`` (for tools outside a Hydra job)."""
    cfg = composed_config([*overrides, "stages=[evaluate]", "evaluate.policies=[agent]", f"evaluate.agent={agent}"])
    return cfg, plan_evaluation(cfg, agent, None)


def agent_tool_parser(prog: str, description: str, overrides_example: str) -> argparse.ArgumentParser:
    """The command line of a tool that drives a trained agent through its evaluation: the
    agent's folder, then the app's overrides (:func:`agent_evaluation`)."""
    parser = argparse.ArgumentParser(
        prog=prog, description=description, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("agent", type=agent_folder, help="a trained agent's folder (.ia_bench_cache/agent/<key>)")
    parser.add_argument("overrides", nargs="*", help=f"the app's overrides ({overrides_example} ...)")
    return parser


def agent_folder(text: str) -> Path:
    folder = Path(text)
    if not (folder / "config.json").is_file():
        raise argparse.ArgumentTypeError(f"{folder}: no config.json; not an agent folder")
    return folder


def _torso_key(variant: EncoderVariant) -> str:
    """An agent's encoder key without a supervised phase: its torso, and the ResNet-18 torso's
    grid where it is not the paper's (the keys of earlier agents unchanged)."""
    grid = (
        f",state_grid={variant.state_grid}"
        if variant.rl_torso == "resnet18" and variant.state_grid != STATE_GRID
        else ""
    )
    return f"rl_torso={variant.rl_torso}{grid}"


def rl_config(cfg: DictConfig, encoder: Path | None, torso: str = "frozen") -> ActorConfig:
    """The RL stage's config: the world in training mode with the chosen reward, the camera,
    the action set, the agent and its actors; the frozen ``encoder``'s features or, without
    one, pixels read by an RL-trained ``torso``. Several ``train_towns`` (the paper's Table 3)
    deal the towns over the actors' envs, with ``apex.actors`` per town and the replay of
    ``rl.memory_multi_town``."""
    world = WorldSpec.from_dict({**_container(cfg.world), "mode": "train"})
    town = TownSpec.from_dict(_container(cfg.town))
    towns = train_towns(cfg, town)
    rl, apex = _container(cfg.rl), _container(cfg.apex)
    if len(towns) > 1:
        rl["memory"], apex["actors"] = rl["memory_multi_town"], apex["actors"] * len(towns)
    env = EnvSpec(
        towns[0],
        TrafficSpec.from_dict(_container(cfg.traffic)),
        world,
        CameraSpec.from_dict(_container(cfg.camera)),
    )
    config = ActorConfig(
        env=_torso_env(cfg, env, torso),
        encoder=None if encoder is None else str(encoder),
        actions=ActionSet.from_dict(_container(cfg.actions)),
        agent=AgentSpec.from_dict(rl),
        apex=ApexSpec.from_dict(apex),
        seed=int(cfg.seed),
        torso=torso,
        towns=tuple(towns) if len(towns) > 1 else (),
        state_grid=EncoderVariant.from_dict(_container(cfg.encoder)).state_grid,
    )
    config.validate()
    return config


def _torso_env(cfg: DictConfig, env: EnvSpec, torso: str) -> EnvSpec:
    noise = cfg.get("oracle_noise")
    try:
        return inputs.torso_env(env, torso, _container(noise) if OmegaConf.is_list(noise) else noise)
    except ValueError as err:
        raise ConfigError(f"oracle_noise: {err}") from None


def train_towns(cfg: DictConfig, town: TownSpec) -> list[TownSpec]:
    """The RL phase's towns: ``train_towns`` by preset name (the job's ``town``, overrides and
    all, where it is one of them), or the job's town alone."""
    names = cfg.get("train_towns")
    if names is None:
        return [town]
    if isinstance(names, str) or not names or len(set(names)) != len(names):
        raise ConfigError(f"train_towns: a list of distinct town presets, or null for the job's town; got {names!r}")
    try:
        return [town if name == town.name else town_spec(str(name)) for name in names]
    except ConfigError as err:
        raise ConfigError(f"train_towns: {err}") from None


def agent_key(config: ActorConfig, encoder_key: str) -> dict:
    """What determines a trained agent; where its actors and learner run (cluster, device, the
    encoder's runtime, threads) and the evaluation's time limit (training episodes have their
    own) do not. The backend does: the process backend's actors play one round staler than the
    inline one's, so the two train different agents from one seed."""
    apex = {k: v for k, v in asdict(config.apex).items() if k not in ("ray_address", "actor_threads")}
    env = config.env.key()
    del env["world"]["eval_timeout_s"]
    key = {
        "encoder": encoder_key,
        "env": env,
        "actions": asdict(config.actions),
        "agent": config.agent.key(),
        "apex": apex,
        "seed": config.seed,
    }
    # their torso widened by RL (AffordanceTorso): not the casts of earlier agents
    if config.torso in inputs.AFFORDANCE_TORSOS:
        key["affordance_width"] = inputs.AFFORDANCE_WIDTH
    # single-town keys as before multi-town training
    return {**key, "towns": [town.key() for town in config.towns]} if config.towns else key
