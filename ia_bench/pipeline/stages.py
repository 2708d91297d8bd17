"""Stages of a job: each validated up front (``plan``), then run inside the job's MLflow run."""

from __future__ import annotations

import dataclasses
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import cv2
import mlflow
import numpy as np
import pandas as pd
import torch
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from ia_bench.affordance.dataset import CollectSpec, collect, load
from ia_bench.affordance.features import FrozenEncoder, probes
from ia_bench.affordance.model import EncoderVariant
from ia_bench.affordance.train import (
    CHECKPOINT,
    TrainSpec,
    confusion_and_samples,
    load_model,
    train,
)
from ia_bench.camera.overlay import HumanView, write_mp4
from ia_bench.camera.renderer import Camera
from ia_bench.camera.samples import colour_labels
from ia_bench.camera.spec import CameraSpec
from ia_bench.evaluation.episode import run_episode
from ia_bench.pipeline import cache
from ia_bench.sim.autopilot import Autopilot
from ia_bench.sim.scenario import scenario_suite
from ia_bench.sim.spec import (
    ConfigError,
    TownSpec,
    TrafficSpec,
    WorldSpec,
    town_spec,
    traffic_spec,
)
from ia_bench.sim.world import World
from ia_bench.vocab import SemanticClass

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
        indices = _scenario_indices(cfg)
        stages.append(Stage("drive", lambda: drive(cfg, World(town, traffic, world), camera, indices)))
    if "collect" in cfg.stages or "pretrain" in cfg.stages:
        data = collect_spec(cfg)
        data_folder = cache.cache_root(cfg.cache_dir) / "dataset" / cache.key(data.as_dict())
        if "collect" in cfg.stages:
            stages.append(Stage("collect", lambda: collect_stage(data, data_folder, int(cfg.dataset.workers))))
        if "pretrain" in cfg.stages:
            if "collect" not in cfg.stages and not (data_folder / "manifest.json").is_file():
                raise ConfigError(f"pretrain: the dataset {data_folder.name} is not collected yet; add 'collect' to stages")
            variant = EncoderVariant.from_dict(OmegaConf.to_container(cfg.encoder, resolve=True))
            variant.validate()
            spec = TrainSpec(epochs=int(cfg.pretrain.epochs), batch_size=int(cfg.pretrain.batch_size), lr=float(cfg.pretrain.lr),
                             adam_eps=float(cfg.pretrain.adam_eps), seed=int(cfg.seed))
            spec.validate()
            encoder_folder = cache.cache_root(cfg.cache_dir) / "encoder" / cache.key([data_folder.name, asdict(variant), asdict(spec), camera.resolution])
            stages.append(Stage("pretrain", lambda: pretrain_stage(data_folder, encoder_folder, camera.resolution, variant, spec)))
    return stages


def collect_spec(cfg: DictConfig) -> CollectSpec:
    """The dataset's full config: resolved town and traffic specs, so that editing a preset
    changes the cache key."""
    d = cfg.dataset
    camera = {**OmegaConf.to_container(cfg.camera, resolve=True), "lateral_augment_m": float(d.lateral_augment_m),
              "yaw_augment_deg": float(d.yaw_augment_deg), "labels": False}
    towns = tuple(dataclasses.asdict(town_spec(t)) for t in d.towns)
    spec = CollectSpec(towns=towns, traffic=dataclasses.asdict(traffic_spec(d.traffic)), camera=camera, shards=int(d.shards),
                       episodes_per_shard=int(d.episodes_per_shard), episode_steps=int(d.episode_steps), warmup_steps=int(d.warmup_steps),
                       validation_every=int(d.validation_every), seed=int(d.seed))
    spec.validate()
    return spec


def collect_stage(spec: CollectSpec, folder: Path, workers: int) -> dict[str, float]:
    with cache.locked(folder):
        manifest = collect(folder, spec, workers)
    samples = sum(e["samples"] for e in manifest["shards"].values())
    mlflow.set_tags({"dataset_key": folder.name})
    metrics = {"dataset_samples": float(samples), "dataset_shards": float(len(manifest["shards"]))}
    mlflow.log_metrics(metrics)
    return metrics


def pretrain_stage(data_folder: Path, folder: Path, resolution: int, variant: EncoderVariant, spec: TrainSpec) -> dict[str, float]:
    """Train (or resume) the encoder variant on the dataset; log its epochs, probes, artifacts."""
    train_arrays, val_arrays = load(data_folder), load(data_folder, "validation")
    with cache.locked(folder):
        history = train(train_arrays, val_arrays, folder, resolution, variant, spec)
    mlflow.set_tags({"dataset_key": data_folder.name, "encoder_key": folder.name})
    for entry in history:
        mlflow.log_metrics({k: float(v) for k, v in entry.items() if k != "epoch"}, step=int(entry["epoch"]))
    model, _ = load_model(folder / CHECKPOINT, resolution, variant)
    metrics = {k: float(v) for k, v in history[-1].items() if k != "epoch"}
    metrics.update(probes(FrozenEncoder(model), train_arrays, val_arrays))
    mlflow.log_metrics({k: v for k, v in metrics.items() if k.startswith("probe_")})
    matrix, shown = confusion_and_samples(model, val_arrays)
    names = [c.name.lower() for c in SemanticClass]
    mlflow.log_text(pd.DataFrame(matrix, index=[f"true_{n}" for n in names], columns=[f"predicted_{n}" for n in names]).to_csv(), "confusion.csv")
    with tempfile.TemporaryDirectory() as tmp:
        torch.save({k: v.half() for k, v in model.encoder.state_dict().items()}, Path(tmp) / "encoder.pt")
        cv2.imwrite(str(Path(tmp) / "samples.png"), cv2.cvtColor(sample_grid(shown), cv2.COLOR_RGB2BGR))
        mlflow.log_artifacts(tmp)
    return metrics


def sample_grid(shown: dict) -> np.ndarray:
    """Rows of RGB | true labels | predicted labels, the light state true / predicted written on."""
    rows = []
    for k in range(len(shown["rgb"])):
        row = np.hstack([shown["rgb"][k], colour_labels(shown["truth"][k]), colour_labels(shown["predicted"][k])]).copy()
        if shown["light_present"][k]:
            text = f"light {'green' if shown['light_green'][k] else 'red'} / {'green' if shown['light_green_predicted'][k] else 'red'}"
            cv2.putText(row, text, (2, 10), cv2.FONT_HERSHEY_SIMPLEX, 0.3, (255, 255, 255), 1, cv2.LINE_AA)
        rows.append(row)
    return np.vstack(rows)


def _filmed(make_policy, camera: CameraSpec, rng: np.random.Generator, frames: list, limit: int):
    """Wrap a policy factory so that its first ``limit`` decisions also record the human view."""
    def factory(world: World):
        policy = make_policy(world)
        view = HumanView(Camera(world, camera))
        view.agent_camera.begin_episode(rng.spawn(1)[0])

        def act():
            if len(frames) < limit:
                frames.append(view.render())
            return policy()
        return act
    return factory


def _scenario_indices(cfg: DictConfig) -> list[int]:
    chosen, size = cfg.drive.scenarios, int(cfg.drive.suite_size)
    if chosen == "all":
        return list(range(size))
    indices = [int(i) for i in chosen]
    bad = [i for i in indices if not 0 <= i < size]
    if bad:
        raise ConfigError(f"drive.scenarios: {bad} not in the suite of {size} (0..{size - 1})")
    return indices


def drive(cfg: DictConfig, world: World, camera: CameraSpec, indices: list[int]) -> dict[str, float]:
    """The autopilot through scenarios of the town's suite; logs a drive summary (and,
    with ``drive.video``, the first scenario as an mp4 of the human view)."""
    suite = scenario_suite(world.town, int(cfg.drive.suite_size), int(cfg.drive.suite_seed))
    records, frames = [], []
    limit = int(float(cfg.drive.video_s) / world.spec.dt)
    for k, i in enumerate(tqdm(indices, desc=f"drive {world.town.spec.name}", unit="scenario")):
        rng = np.random.default_rng([int(cfg.seed), i])
        filming = bool(cfg.drive.video) and k == 0
        make_policy = _filmed(Autopilot, camera, rng, frames, limit) if filming else Autopilot
        records.append(run_episode(world, make_policy, rng, suite[i], scenario_index=i, seed=int(cfg.seed)).as_dict())
        if filming:
            with tempfile.TemporaryDirectory() as tmp:
                mlflow.log_artifact(str(write_mp4(frames, Path(tmp) / "drive.mp4")))
    table = pd.DataFrame(records)
    total = lambda col: float(table[col].sum())  # noqa: E731
    metrics = {
        "distance_m": total("distance_m"),
        "intersections_crossed": total("intersections_crossed"),
        "intersections_pct": 100.0 * total("intersections_crossed") / max(total("intersections_total"), 1.0),
        "lights_passed": total("lights_passed"),
        "red_lights": total("red_lights"),
        "collisions_vehicle": total("collisions_vehicle"),
        "collisions_pedestrian": total("collisions_pedestrian"),
        "collisions_static": total("collisions_static"),
        "infractions": total("red_lights") + total("collisions_vehicle") + total("collisions_pedestrian") + total("collisions_static"),
        "pedestrians_encountered": total("pedestrians_encountered"),
        "pedestrians_passed": total("pedestrians_passed"),
        "sim_steps_per_s": total("steps") / max(total("wall_s"), 1e-9),
        "episodes": float(len(table)),
    }
    mlflow.log_metrics(metrics)
    mlflow.log_table(table, "drive_records.json")
    mlflow.log_text(table.to_csv(index=False), "drive_records.csv")
    print(table[["scenario", "reason", "intersections_crossed", "red_lights", "collisions_vehicle", "collisions_pedestrian", "distance_m"]].to_string(index=False))
    return metrics
