"""The RL stage: Rainbow-IQN Ape-X on the frozen encoder's features, logged to MLflow."""

from __future__ import annotations

from pathlib import Path

import mlflow

from ia_bench.rl.apex import train
from ia_bench.rl.spec import ActorConfig

PIXEL_STACK_BYTES = 4 * 288 * 288 * 3  # what one transition's image stack takes in a pixel replay at the paper's size


def train_stage(config: ActorConfig, folder: Path) -> dict[str, float]:
    """Train (or resume) the agent in its cache folder; log each round, the replay's memory
    against a pixel replay's, and the snapshots as artifacts."""
    mlflow.set_tag("agent_key", folder.name)
    progress = train(config, folder, lambda metrics, step: mlflow.log_metrics(metrics, step=step))
    snapshots = sorted(folder.glob("snapshot-*.pt"))
    for path in snapshots:
        mlflow.log_artifact(str(path), "snapshots")
    metrics = {"train_actor_steps": float(progress.actor_steps), "train_snapshots": float(len(snapshots)),
               "replay_pixel_stack_bytes": float(PIXEL_STACK_BYTES)}
    mlflow.log_metrics(metrics)
    return metrics
