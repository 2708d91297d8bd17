"""Stages of a job: each validated up front (``plan``), then run inside the job's MLflow run."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Callable

from omegaconf import DictConfig, OmegaConf

from ia_bench.affordance.model import EncoderVariant
from ia_bench.affordance.train import TrainSpec
from ia_bench.camera.spec import CameraSpec
from ia_bench.pipeline import cache
from ia_bench.pipeline.drive import drive, scenario_indices
from ia_bench.pipeline.supervised import collect_spec, collect_stage, pretrain_stage
from ia_bench.sim.spec import ConfigError, TownSpec, TrafficSpec, WorldSpec
from ia_bench.sim.world import World

KNOWN_STAGES = ("drive", "collect", "pretrain")


@dataclass
class Stage:
    name: str
    run: Callable[[], dict[str, float]]


def plan(cfg: DictConfig) -> list[Stage]:
    """Validate the config for the asked stages and return them, ready to run in order."""
    unknown = [s for s in cfg.stages if s not in KNOWN_STAGES]
    if unknown:
        raise ConfigError(f"stages: unknown stage(s) {unknown}; known: {list(KNOWN_STAGES)}")
    town = TownSpec.from_dict(OmegaConf.to_container(cfg.town, resolve=True))
    traffic = TrafficSpec.from_dict(OmegaConf.to_container(cfg.traffic, resolve=True))
    world = WorldSpec.from_dict(OmegaConf.to_container(cfg.world, resolve=True))
    camera = CameraSpec.from_dict(OmegaConf.to_container(cfg.camera, resolve=True))
    stages = []
    if "drive" in cfg.stages:
        indices = scenario_indices(cfg)
        stages.append(Stage("drive", lambda: drive(cfg, World(town, traffic, world), camera, indices)))
    if "collect" in cfg.stages or "pretrain" in cfg.stages:
        datasets = {name: (spec, cache.cache_root(cfg.cache_dir) / "dataset" / cache.key(spec.as_dict()))
                    for name, spec in (("dataset", collect_spec(cfg)), ("test_dataset", collect_spec(cfg, test=True))) if spec is not None}
        data_folder = datasets["dataset"][1]
        test_folder = datasets["test_dataset"][1] if "test_dataset" in datasets else None
        if "collect" in cfg.stages:
            stages.append(Stage("collect", lambda: collect_stage(datasets, int(cfg.dataset.workers))))
        if "pretrain" in cfg.stages:
            missing = [folder.name for _, folder in datasets.values() if not (folder / "manifest.json").is_file()]
            if "collect" not in cfg.stages and missing:
                raise ConfigError(f"pretrain: the dataset(s) {missing} are not collected yet; add 'collect' to stages")
            variant = EncoderVariant.from_dict(OmegaConf.to_container(cfg.encoder, resolve=True))
            variant.validate()
            spec = TrainSpec(epochs=int(cfg.pretrain.epochs), batch_size=int(cfg.pretrain.batch_size), lr=float(cfg.pretrain.lr),
                             adam_eps=float(cfg.pretrain.adam_eps), seed=int(cfg.seed), precision=str(cfg.pretrain.precision),
                             device=str(cfg.pretrain.device))
            spec.validate()
            encoder_folder = cache.cache_root(cfg.cache_dir) / "encoder" / cache.key([data_folder.name, asdict(variant), {**asdict(spec), "device": None}, camera.resolution])
            stages.append(Stage("pretrain", lambda: pretrain_stage(data_folder, test_folder, encoder_folder, camera.resolution, variant, spec)))
    return stages
