"""The drive stage: the autopilot through scenarios of the town's suite, as a drive summary."""

from __future__ import annotations

import tempfile
from pathlib import Path

import mlflow
import numpy as np
import pandas as pd
from omegaconf import DictConfig
from tqdm import tqdm

from ia_bench.camera.overlay import HumanView, write_mp4
from ia_bench.camera.renderer import Camera
from ia_bench.camera.spec import CameraSpec
from ia_bench.evaluation.episode import run_episode
from ia_bench.sim.autopilot import Autopilot
from ia_bench.sim.scenario import scenario_suite
from ia_bench.sim.spec import ConfigError
from ia_bench.sim.world import World


def scenario_indices(cfg: DictConfig) -> list[int]:
    chosen, size = cfg.drive.scenarios, int(cfg.drive.suite_size)
    if chosen == "all":
        return list(range(size))
    indices = [int(i) for i in chosen]
    bad = [i for i in indices if not 0 <= i < size]
    if bad:
        raise ConfigError(f"drive.scenarios: {bad} not in the suite of {size} (0..{size - 1})")
    return indices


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
