"""The drive stage: the autopilot through scenarios of the town's suite, as a drive summary."""

from __future__ import annotations

import mlflow
from omegaconf import DictConfig

from ia_bench.config import ConfigError
from ia_bench.env import EnvSpec
from ia_bench.evaluation.metrics import aggregate
from ia_bench.evaluation.policies import PolicySpec
from ia_bench.evaluation.protocol import Protocol, evaluate
from ia_bench.evaluation.suites import Suite


def scenario_indices(cfg: DictConfig, suite: Suite) -> list[int]:
    chosen, size = cfg.drive.scenarios, len(suite.scenarios)
    if chosen == "all":
        return list(range(size))
    indices = [int(i) for i in chosen]
    bad = [i for i in indices if not 0 <= i < size]
    if bad:
        raise ConfigError(f"drive.scenarios: {bad} not in the suite of {size} (0..{size - 1})")
    return indices


def drive(cfg: DictConfig, env: EnvSpec, suite: Suite, indices: list[int]) -> dict[str, float]:
    """The autopilot once through each scenario, in this process (the protocol's episodes with
    the job's world and weathers); logs a drive summary and, with ``drive.video``, the first
    scenario as ``drive.mp4`` (the human view)."""
    video_s = float(cfg.drive.video_s) if cfg.drive.video else 0.0
    protocol = Protocol(suite, env, runs=1, scenarios=tuple(indices), seed=int(cfg.seed), workers=1, video_s=video_s)
    table, video = evaluate(PolicySpec("autopilot"), protocol, "drive")
    if video is not None:
        mlflow.log_artifact(str(video))
    metrics = {
        **aggregate(table, suite),
        "sim_steps_per_s": float(table["steps"].sum() / max(table["wall_s"].sum(), 1e-9)),
    }
    mlflow.log_metrics(metrics)
    mlflow.log_table(table, "drive_records.json")
    mlflow.log_text(table.to_csv(index=False), "drive_records.csv")
    print(
        table[
            [
                "scenario",
                "reason",
                "intersections_crossed",
                "red_lights",
                "collisions_vehicle",
                "collisions_pedestrian",
                "distance_m",
            ]
        ].to_string(index=False)
    )
    return metrics
