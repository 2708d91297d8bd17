"""The RL stage: Rainbow-IQN Ape-X on the frozen encoder's features, logged to MLflow."""

from __future__ import annotations

import sys
from pathlib import Path

import mlflow
import numpy as np

from ia_bench import sealed
from ia_bench.affordance.dataset import calibration_stacks
from ia_bench.affordance.model import frames_tensor
from ia_bench.affordance.runtime import (
    CALIBRATION_STACKS,
    INT8,
    quantize,
    quantized_path,
)
from ia_bench.affordance.train import load_model
from ia_bench.pipeline import cache, termination
from ia_bench.rl import inputs
from ia_bench.rl.apex import train
from ia_bench.rl.snapshots import snapshot_path, snapshot_steps, trained_steps
from ia_bench.rl.spec import ActorConfig

# one transition's RGB stack in a pixel replay at the paper's size
PIXEL_STACK_BYTES = int(np.prod(inputs.state_shape("dqn", 288)))


def _log_round(metrics: dict[str, float], step: int) -> None:
    mlflow.log_metrics(metrics, step=step)


def quantized_encoder(checkpoint: Path, data_folder: Path) -> Path:
    """The int8 model of the encoder at ``checkpoint`` (``rl.encoder_precision=int8``), quantized
    once per encoder, under its cache lock, on stacks of the dataset it was trained on."""
    xml = quantized_path(checkpoint)
    with cache.locked(checkpoint.parent):
        if not sealed.is_sealed(xml):
            print(
                f"ia_bench: train: quantizing the encoder {checkpoint.parent.name} to int8 (once)",
                file=sys.stderr,
                flush=True,
            )
            model, _ = load_model(checkpoint)
            stacks = calibration_stacks(data_folder, CALIBRATION_STACKS)
            quantize(model.encoder, frames_tensor(stacks, model.variant.frames_in).numpy(), xml)
    return xml


def train_stage(config: ActorConfig, folder: Path, data_folder: Path | None = None) -> dict[str, float]:
    """Train (or resume) the agent in its cache folder; log each round, the replay's memory
    against a pixel replay's, and the snapshots as artifacts. An int8 encoder is quantized first,
    on stacks of ``data_folder`` (the encoder's dataset)."""
    if config.agent.encoder_precision == INT8:
        quantized_encoder(Path(config.encoder), data_folder)
    mlflow.set_tags({"agent_key": folder.name, "rl_encoder_precision": config.agent.encoder_precision})  # auto resolved
    with cache.locked(folder):  # parallel jobs wanting this agent (e.g. one per evaluation suite) wait for it
        done = trained_steps(folder)
        cache.announce("train", folder, done >= config.agent.steps, done > 0)
        with termination.deferred():  # a SIGTERM ends the loop at its round's end, checkpointed there
            progress = train(config, folder, _log_round, stop=termination.requested)
        termination.check()
    snapshots = snapshot_steps(folder)
    for step in snapshots:
        mlflow.log_artifact(str(snapshot_path(folder, step)), "snapshots")
    metrics = {
        "train_actor_steps": float(progress.actor_steps),
        "train_snapshots": float(len(snapshots)),
        "replay_pixel_stack_bytes": float(PIXEL_STACK_BYTES),
    }
    if progress.wall_s is not None:  # the RL phase's wall time, its segments summed
        metrics["train_wall_s"] = progress.wall_s
    mlflow.log_metrics(metrics)
    return metrics
