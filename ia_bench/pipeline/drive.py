"""The drive stage: the autopilot through scenarios of the town's suite, as a drive summary."""

from __future__ import annotations

import tempfile
from pathlib import Path

import mlflow
import numpy as np
import pandas as pd
from omegaconf import DictConfig
from tqdm import tqdm

from ia_bench.camera.overlay import write_mp4
from ia_bench.env import UrbanDrivingEnv
from ia_bench.evaluation.episode import run_episode
from ia_bench.evaluation.metrics import aggregate
from ia_bench.evaluation.policies import AutopilotPolicy
from ia_bench.evaluation.suites import Suite
from ia_bench.sim.spec import ConfigError


def scenario_indices(cfg: DictConfig, suite: Suite) -> list[int]:
    chosen, size = cfg.drive.scenarios, len(suite.scenarios)
    if chosen == "all":
        return list(range(size))
    indices = [int(i) for i in chosen]
    bad = [i for i in indices if not 0 <= i < size]
    if bad:
        raise ConfigError(f"drive.scenarios: {bad} not in the suite of {size} (0..{size - 1})")
    return indices


def drive(cfg: DictConfig, env: UrbanDrivingEnv, suite: Suite, indices: list[int]) -> dict[str, float]:
    """The autopilot through scenarios of the town's suite; logs a drive summary (and,
    with ``drive.video``, the first scenario as an mp4 of the human view)."""
    records, frames, policy = [], [], AutopilotPolicy()
    film_steps = int(float(cfg.drive.video_s) / env.world.spec.dt) if cfg.drive.video else 0
    for k, i in enumerate(tqdm(indices, desc=f"drive {suite.town}", unit="scenario")):
        seed = int(np.random.SeedSequence([int(cfg.seed), i]).generate_state(1)[0])
        records.append(run_episode(env, policy, suite.scenarios[i], seed, i, frames=frames if k == 0 else None,
                                   film_steps=film_steps).as_dict())
    if frames:
        with tempfile.TemporaryDirectory() as tmp:
            mlflow.log_artifact(str(write_mp4(frames, Path(tmp) / "drive.mp4")))
    table = pd.DataFrame(records)
    metrics = {**aggregate(table), "sim_steps_per_s": float(table["steps"].sum() / max(table["wall_s"].sum(), 1e-9))}
    mlflow.log_metrics(metrics)
    mlflow.log_table(table, "drive_records.json")
    mlflow.log_text(table.to_csv(index=False), "drive_records.csv")
    print(table[["scenario", "reason", "intersections_crossed", "red_lights", "collisions_vehicle", "collisions_pedestrian", "distance_m"]].to_string(index=False))
    return metrics
