"""The RL stage: Rainbow-IQN Ape-X on the frozen encoder's features, logged to MLflow."""

from __future__ import annotations

from pathlib import Path

import mlflow
import numpy as np

from ia_bench.pipeline import cache, termination
from ia_bench.rl import inputs
from ia_bench.rl.apex import train
from ia_bench.rl.snapshots import snapshot_path, snapshot_steps, trained_steps
from ia_bench.rl.spec import ActorConfig

PIXEL_STACK_BYTES = int(np.prod(inputs.state_shape("dqn", 288)))  # one transition's RGB stack in a pixel replay at the paper's size


def _log_round(metrics: dict[str, float], step: int) -> None:
    termination.check()  # a SIGTERM whose exception Python dropped ends the run here, at the next round
    mlflow.log_metrics(metrics, step=step)


def train_stage(config: ActorConfig, folder: Path) -> dict[str, float]:
    """Train (or resume) the agent in its cache folder; log each round, the replay's memory
    against a pixel replay's, and the snapshots as artifacts."""
    mlflow.set_tags({"agent_key": folder.name, "rl_encoder_precision": config.agent.encoder_precision})  # auto resolved
    with cache.locked(folder):  # parallel jobs wanting this agent (e.g. one per evaluation suite) wait for it
        done = trained_steps(folder)
        cache.announce("train", folder, done >= config.agent.steps, done > 0)
        progress = train(config, folder, _log_round)
    snapshots = snapshot_steps(folder)
    for step in snapshots:
        mlflow.log_artifact(str(snapshot_path(folder, step)), "snapshots")
    metrics = {"train_actor_steps": float(progress.actor_steps), "train_snapshots": float(len(snapshots)),
               "replay_pixel_stack_bytes": float(PIXEL_STACK_BYTES)}
    mlflow.log_metrics(metrics)
    return metrics
