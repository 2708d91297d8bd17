"""Training the affordance model on a collected dataset, with a checkpoint every epoch and
every ``CHECKPOINT_EVERY_BATCHES`` batches within one.

A killed run resumes from its last checkpoint, within its epoch where it was killed there; a
checkpoint of another architecture (resolution or variant) is refused with a message naming
the file, never overwritten.
Validation metrics per epoch: each loss term, mIoU and per-class IoU, traffic-light
presence and state accuracy, distance, lateral and rotation errors (SI units).

``precision="bf16"`` trains under ``torch.autocast`` (weights, optimiser state and the loss
stay float32): on a CPU with AVX512-BF16 it is about 3x faster than float32 at 96x96, which is
what makes the mini scale fit a CPU; on one without, ~14x slower (see ``resolve_precision``).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ia_bench import sealed
from ia_bench.affordance.model import (
    LIGHT_RANGE_M,
    ROTATION_SCALE,
    AffordanceModel,
    EncoderVariant,
    affordance_loss,
    frames_tensor,
)
from ia_bench.clock import RunClock
from ia_bench.config import ConfigError, check_field, identity_fields, spec_from_dict
from ia_bench.precision import AUTO, PRECISIONS, resolve_precision
from ia_bench.sim.world import LIGHT_TYPES
from ia_bench.vocab import Manoeuvre, SemanticClass

CHECKPOINT = "checkpoint.pt"
# The pretrain stage's measures beside the checkpoint: summary.json, probes.npz, confusion.csv,
# samples.png, encoder.pt
OUTPUTS = "outputs"
# Also within an epoch, every this many batches (at the mini scale's one epoch of 2.7k batches,
# ~6 min of work): a killed run resumes at that batch, not at the epoch's start.
CHECKPOINT_EVERY_BATCHES = 500
STATIC_CLASSES = (SemanticClass.ROAD, SemanticClass.SIDEWALK, SemanticClass.BACKGROUND)
CLASS_WEIGHTINGS = ("none", "inverse_sqrt")
LIGHT_STATE_WEIGHTINGS = ("none", "balanced")
LR_SCHEDULES = ("constant", "cosine")
LATER_FIELDS = (
    "class_weighting",
    "lr_schedule",
    "light_state_weighting",
)  # TrainSpec's fields added after the first encoders were trained


@dataclass(frozen=True)
class TrainSpec:
    epochs: int = 20
    batch_size: int = 32
    lr: float = 5e-5
    adam_eps: float = 3e-4
    seed: int = 1
    precision: str = "fp32"  # fp32 | bf16 (autocast) | auto (resolve_precision: held resolved)
    device: str = "cpu"  # cpu | cuda
    # the segmentation loss's: none (the paper's) | inverse_sqrt (see segmentation_class_weights)
    class_weighting: str = "none"
    # constant (the paper's) | cosine: from lr to 0 over the run's batches (see learning_rate)
    lr_schedule: str = "constant"
    # the light-state loss's: none (the paper's) | balanced (see light_state_class_weights)
    light_state_weighting: str = "none"

    def __post_init__(self):
        object.__setattr__(self, "precision", resolve_precision(self.precision, self.device))

    @classmethod
    def from_dict(cls, data: dict, where: str = "pretrain") -> TrainSpec:
        return spec_from_dict(cls, dict(data), where)

    def validate(self, where: str = "pretrain") -> None:
        for name in ("epochs", "batch_size"):
            check_field(getattr(self, name) > 0, where, name, "must be > 0")
        check_field(self.lr > 0 and self.adam_eps > 0, where, "lr", "lr and adam_eps must be > 0")
        check_field(self.precision in PRECISIONS, where, "precision", f"must be one of {sorted(PRECISIONS)} or {AUTO}")
        check_field(
            self.class_weighting in CLASS_WEIGHTINGS,
            where,
            "class_weighting",
            f"must be one of {list(CLASS_WEIGHTINGS)}",
        )
        check_field(
            self.light_state_weighting in LIGHT_STATE_WEIGHTINGS,
            where,
            "light_state_weighting",
            f"must be one of {list(LIGHT_STATE_WEIGHTINGS)}",
        )
        check_field(self.lr_schedule in LR_SCHEDULES, where, "lr_schedule", f"must be one of {list(LR_SCHEDULES)}")
        check_field(
            self.device == "cpu" or (self.device == "cuda" and torch.cuda.is_available()),
            where,
            "device",
            "must be 'cpu', or 'cuda' on a machine with a CUDA GPU",
        )

    def trained_by(self, variant: EncoderVariant) -> dict:
        """What ``variant``'s trained weights depend on (the encoder's cache key): not the
        device, nor a field the variant does not use, which keys as its default: the
        segmentation's class weights without a segmentation loss (``noseg``), the light-state
        weights without a light-state loss (``notl``), and for the frozen random encoder all
        but its seed and the measures' precision. So one encoder is one cache entry, whatever
        the scale preset sets for the losses it lacks. The fields added after the first
        encoders were trained count only where they differ from their defaults, so that those
        encoders keep their keys."""
        unused = set()
        if not variant.train:
            unused |= {f.name for f in fields(self)} - {"seed", "precision"}
        if not variant.segmentation:
            unused.add("class_weighting")
        if not variant.light_state:
            unused.add("light_state_weighting")
        used = replace(self, **{f.name: f.default for f in fields(self) if f.name in unused})
        return {**identity_fields(used, LATER_FIELDS), "device": None}

    def learning_rate(self, step: int, steps: int) -> float:
        """The rate of batch ``step`` of ``steps``: constant, or cosine (Loshchilov & Hutter
        2017, no restart), lr * (1 + cos(pi * step / steps)) / 2. A function of the step alone,
        so that a resumed run continues the schedule where the killed one stopped."""
        if self.lr_schedule == "constant":
            return self.lr
        return self.lr * 0.5 * (1.0 + math.cos(math.pi * step / steps))

    def autocast(self):
        return torch.autocast(self.device, dtype=PRECISIONS[self.precision], enabled=self.precision != "fp32")

    @property
    def memory_format(self) -> torch.memory_format:
        """The layout of the convolutions' weights and inputs: channels last under bf16, where
        oneDNN's bf16 kernels want it (a training batch of 32 at 96x96 on 2 cores: 0.91 against
        1.33 s, measured); the default under fp32, where channels last is the slower."""
        return torch.channels_last if self.precision == "bf16" else torch.contiguous_format


def segmentation_class_weights(labels: np.ndarray, weighting: str, chunk: int = 256) -> torch.Tensor | None:
    """The segmentation loss's class weights from the training labels (N, masks, H, W):
    ``inverse_sqrt`` weighs each class by 1 / sqrt(its pixel frequency), relative to the most
    frequent class; ``none``: None (plain cross-entropy).

    Why: vehicles, pedestrians and lights cover ~1% of the pixels of a 96x96 view. With the
    few thousand updates of the mini scale, plain cross-entropy never predicts them (IoU 0),
    and the features then hold little about obstacles. The square root (milder than the
    inverse frequency) keeps the large classes' boundaries where they are.
    """
    if weighting == "none":
        return None
    counts = np.zeros(len(SemanticClass))
    for start in range(0, len(labels), chunk):  # bincount per chunk: no int64 copy of the whole split
        counts += np.bincount(labels[start : start + chunk].ravel(), minlength=len(SemanticClass))
    weights = 1.0 / np.sqrt(np.maximum(counts / counts.sum(), 1e-6))  # an absent class: weight capped at 1000
    return torch.tensor(weights / weights.min(), dtype=torch.float32)


def light_state_class_weights(
    light_present: np.ndarray, light_green: np.ndarray, weighting: str
) -> torch.Tensor | None:
    """The light-state loss's (red, green) weights from the training split's frames with a
    light in view: ``balanced`` weighs each state by n / (2 n_state), so that red and green
    count alike (King & Zeng 2001's balanced weights, scikit-learn's ``"balanced"``);
    ``none``: None (plain cross-entropy).

    Why try it: the autopilot waits at red, so ~87% of the frames with a light hold a red one,
    and the mini encoder reads green poorly (recall 0.59 on the unseen towns, red 0.94). At the
    mini scale it did not help (88.8% -> 89.3%, green recall unchanged: the errors come from
    memorised training frames, see docs/experiments/2026-12-14-supervised-phase.md), so it is
    off there too.
    """
    if weighting == "none":
        return None
    counts = np.bincount(light_green[light_present > 0].astype(np.int64), minlength=2).astype(np.float64)
    return torch.tensor(counts.sum() / (2.0 * np.maximum(counts, 1.0)), dtype=torch.float32)


def batch_tensors(
    arrays: dict[str, np.ndarray],
    idx: np.ndarray,
    variant: EncoderVariant,
    device: str = "cpu",
    memory_format: torch.memory_format = torch.contiguous_format,
) -> dict[str, torch.Tensor]:
    """Samples ``idx`` as the model's inputs (frames in ``memory_format``) and targets, on ``device``."""
    frames = frames_tensor(arrays["images"][idx], variant.frames_in).contiguous(memory_format=memory_format)
    longs = {
        name: torch.from_numpy(arrays[name][idx].astype(np.int64))
        for name in ("light_present", "light_green", "in_intersection", "command")
    }
    floats = {
        name: torch.from_numpy(arrays[name][idx].astype(np.float32))
        for name in ("light_distance", "lateral_distance", "rotation")
    }
    labels = torch.from_numpy(arrays["labels"][idx][:, -variant.masks_out :].astype(np.int64))  # (B, masks, H, W)
    return {k: v.to(device) for k, v in {"frames": frames, "labels": labels, **longs, **floats}.items()}


def _signature(resolution: int, variant: EncoderVariant) -> dict:
    return {"resolution": resolution, **variant.trained_by()}


def encoder_folder(text: str) -> Path:
    """An argument naming a trained encoder's folder (``argparse``'s ``type``): refused, with
    why, where it holds no checkpoint (a dataset's folder given for an encoder's, say)."""
    folder = Path(text)
    if not (folder / CHECKPOINT).is_file():
        raise argparse.ArgumentTypeError(f"{folder}: no {CHECKPOINT}; not an encoder folder")
    return folder


def read_signature(path: Path) -> dict:
    """The architecture a checkpoint was saved with (resolution and variant fields), its
    tensors memory-mapped, not read."""
    return sealed.load_torch(path, mmap=True)["signature"]


def load_model(
    path: Path, resolution: int | None = None, variant: EncoderVariant | None = None
) -> tuple[AffordanceModel, dict]:
    """A trained (or random) model from its checkpoint; refuses another architecture."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such encoder checkpoint")
    state = sealed.load_torch(path)
    sig = {k: v for k, v in state["signature"].items() if k != "rl_torso"}  # older checkpoints' signatures held it
    if resolution is not None and variant is not None and sig != _signature(resolution, variant):
        raise ConfigError(
            f"{path}: a checkpoint of another architecture ({sig}); expected {_signature(resolution, variant)}"
        )
    with torch.device("meta"):  # no random initialisation of ~60M weights that the checkpoint's replace (~1 s)
        model = AffordanceModel(
            sig["resolution"], EncoderVariant(**{k: v for k, v in sig.items() if k != "resolution"})
        )
    model.load_state_dict(state["model"], assign=True)
    return model.eval(), state


@torch.no_grad()
def evaluate(
    model: AffordanceModel,
    arrays: dict[str, np.ndarray],
    prefix: str = "val",
    spec: TrainSpec = TrainSpec(),
    batch_size: int = 64,
) -> dict[str, float]:
    """The metrics of a split, each named ``<prefix>_<metric>`` (or bare with no prefix); ``miou_static`` is the
    mIoU over road, sidewalk and background (the classes a town's layout consists of). The
    segmentation loss here is the plain cross-entropy, comparable across class weightings."""
    model.eval()
    variant = model.variant
    n = len(arrays["speed"])
    sums: dict[str, float] = {}
    inter, union = np.zeros(len(SemanticClass)), np.zeros(len(SemanticClass))
    counts = {"present": 0, "state_ok": 0, "presence_ok": 0, "intersection_ok": 0, "distance": 0.0}
    lateral_error, rotation_error = np.zeros(n), np.zeros(n)  # per frame: |predicted - true| (m, rad)
    placements = {
        name: [0, 0] for name in LIGHT_TYPES if name != "none"
    }  # frames with that light, their state read right
    state_confusion = np.zeros((2, 2))  # (true red/green, predicted red/green) where a light is present
    # a split of the mini scale's takes minutes: a bar, gone once done
    for start in tqdm(range(0, n, batch_size), desc=f"measure {prefix or 'split'}", unit="batch", leave=False):
        idx = np.arange(start, min(n, start + batch_size))
        batch = batch_tensors(arrays, idx, variant, spec.device, spec.memory_format)
        with spec.autocast():
            out = {k: v.float() for k, v in model(batch["frames"], batch["command"]).items()}
        batch, out = {k: v.cpu() for k, v in batch.items()}, {k: v.cpu() for k, v in out.items()}
        for name, value in affordance_loss(out, batch, variant).items():
            sums[name] = sums.get(name, 0.0) + float(value) * len(idx)
        predicted = out["masks"].argmax(dim=2).numpy()
        truth = batch["labels"].numpy()
        for c in SemanticClass:
            inter[c] += np.sum((predicted == c) & (truth == c))
            union[c] += np.sum((predicted == c) | (truth == c))
        present = batch["light_present"].bool()
        counts["presence_ok"] += int((out["light_presence"].argmax(1) == batch["light_present"]).sum())
        counts["present"] += int(present.sum())
        state_ok = (out["light_state"].argmax(1) == batch["light_green"]) & present
        counts["state_ok"] += int(state_ok.sum())
        for name, tally in placements.items():
            placed = torch.from_numpy(arrays["light_type"][idx] == LIGHT_TYPES[name]) & present
            tally[0] += int(placed.sum())
            tally[1] += int((state_ok & placed).sum())
        np.add.at(
            state_confusion, (batch["light_green"][present].numpy(), out["light_state"].argmax(1)[present].numpy()), 1
        )
        counts["distance"] += float(
            (out["regression"][present, 0] * LIGHT_RANGE_M - batch["light_distance"][present]).abs().sum()
        )
        counts["intersection_ok"] += int((out["intersection"].argmax(1) == batch["in_intersection"]).sum())
        lateral_error[idx] = (out["regression"][:, 1] - batch["lateral_distance"]).abs().numpy()
        rotation_error[idx] = (out["regression"][:, 2] * ROTATION_SCALE - batch["rotation"]).abs().numpy()
    iou = np.where(union > 0, inter / np.maximum(union, 1), np.nan)
    metrics = {f"loss_{k}": v / n for k, v in sums.items()}
    metrics.update({f"iou_{c.name.lower()}": float(iou[c]) for c in SemanticClass if not np.isnan(iou[c])})
    metrics["miou"] = float(np.nanmean(iou))
    metrics["miou_static"] = float(np.nanmean(iou[list(STATIC_CLASSES)]))
    metrics["light_presence_acc"] = counts["presence_ok"] / n
    metrics["intersection_acc"] = counts["intersection_ok"] / n
    metrics["lateral_mae_m"] = float(lateral_error.mean())
    metrics["rotation_mae_deg"] = float(np.degrees(rotation_error.mean()))
    # Inside an intersection the reference is the route's connector, which the camera shows no
    # marking of and unconditioned heads are not told (no command): the turns' share of the
    # error, and per turn command, beside the guess that knows only the command.
    inside = arrays["in_intersection"] > 0.5
    places = {
        "lane": ~inside,
        "intersection": inside,
        **{f"intersection_{m.name.lower()}": inside & (arrays["command"] == m.command) for m in Manoeuvre},
    }
    for where, frames in places.items():
        if frames.any():
            metrics[f"lateral_mae_{where}_m"] = float(lateral_error[frames].mean())
            metrics[f"lateral_mae_constant_{where}_m"] = _median_guess_error(arrays["lateral_distance"][frames])
            metrics[f"rotation_mae_{where}_deg"] = float(np.degrees(rotation_error[frames].mean()))
            metrics[f"rotation_mae_constant_{where}_deg"] = float(
                np.degrees(_median_guess_error(arrays["rotation"][frames]))
            )
    # The best constant guess's errors (the split's median): the heads have learned only what
    # they beat. Viewpoint augmentation spreads the labels (about 0.5 m and 5 deg at the mini scale).
    metrics["lateral_mae_constant_m"] = _median_guess_error(arrays["lateral_distance"])
    metrics["rotation_mae_constant_deg"] = float(np.degrees(_median_guess_error(arrays["rotation"])))
    if counts["present"]:
        metrics["light_state_acc"] = counts["state_ok"] / counts["present"]
        # the mean of the red and the green recall: a light is red most of the time an
        # autopilot sees it (it waits at red), so plain accuracy flatters a red-only guess
        recalls = np.diag(state_confusion) / np.maximum(state_confusion.sum(1), 1)
        metrics["light_state_balanced_acc"] = float(recalls[state_confusion.sum(1) > 0].mean())
        metrics["light_distance_mae_m"] = counts["distance"] / counts["present"]
        # per placement: the far-side US lights are the few-pixel ones (the paper's reason for 288x288)
        metrics.update(
            {f"light_state_acc_{name}": ok / n_placed for name, (n_placed, ok) in placements.items() if n_placed}
        )
    return {f"{prefix}_{k}" if prefix else k: v for k, v in metrics.items()}


def _median_guess_error(values: np.ndarray) -> float:
    """The mean absolute error of always guessing the median, the best constant under it."""
    return float(np.abs(values - np.median(values)).mean())


@torch.no_grad()
def confusion_and_samples(
    model: AffordanceModel, arrays: dict[str, np.ndarray], samples: int = 4
) -> tuple[np.ndarray, dict]:
    """The (true, predicted) confusion counts of the current frame's mask over a split, and the
    first ``samples`` samples' predictions (for a picture)."""
    model.eval()
    matrix = np.zeros((len(SemanticClass), len(SemanticClass)), np.int64)
    shown: dict[str, np.ndarray] = {}
    n = len(arrays["speed"])
    for start in range(0, n, 64):
        idx = np.arange(start, min(n, start + 64))
        batch = batch_tensors(arrays, idx, model.variant)
        out = model(batch["frames"], batch["command"])
        predicted, truth = out["masks"][:, -1].argmax(1).numpy(), batch["labels"][:, -1].numpy()
        matrix += np.bincount(
            truth.ravel() * len(SemanticClass) + predicted.ravel(), minlength=len(SemanticClass) ** 2
        ).reshape(matrix.shape)
        if not shown:
            k = min(samples, len(idx))
            shown = {
                "rgb": arrays["images"][idx[:k], -1],
                "truth": truth[:k],
                "predicted": predicted[:k],
                "light_green": arrays["light_green"][idx[:k]],
                "light_present": arrays["light_present"][idx[:k]],
                "light_green_predicted": out["light_state"][:k].argmax(1).numpy(),
            }
    return matrix, shown


def train(
    train_arrays: dict[str, np.ndarray],
    val_arrays: dict[str, np.ndarray],
    out_dir: str | Path,
    resolution: int,
    variant: EncoderVariant,
    spec: TrainSpec,
    checkpointed: Callable[[], None] = lambda: None,
) -> list[dict[str, float]]:
    """Train (or, for a frozen random encoder, only initialise) and return the per-epoch history.
    ``checkpointed`` is called after each checkpoint is written: where a caller that must stop
    (the pipeline, on a SIGTERM) loses no batch by raising."""
    spec.validate()
    variant.validate()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / CHECKPOINT
    torch.manual_seed(spec.seed)
    model = AffordanceModel(resolution, variant)
    history: list[dict[str, float]] = []
    state, position = None, None
    clock = RunClock()  # this segment's training time counts from here
    wall_before = 0.0  # the seconds of the segments before: None where a checkpoint of before they were kept
    if path.exists():
        model, state = load_model(path, resolution, variant)
        history, position, wall_before = state["history"], state.get("position"), state.get("wall_s")

    def wall_s() -> float | None:
        return None if wall_before is None else wall_before + clock.seconds()

    model.to(spec.device, memory_format=spec.memory_format)  # before the optimiser: it updates these tensors
    # fused: one pass over the ~50M weights, most of them the FC heads' 8192 x 1024 layers
    # (measured on 2 cores: 35 ms a step, against 160 ms for the per-tensor loop)
    optimiser = torch.optim.Adam(model.parameters(), lr=spec.lr, eps=spec.adam_eps, fused=True)
    if state is not None and state["optimizer"] is not None:
        optimiser.load_state_dict(state["optimizer"])
    epochs = spec.epochs if variant.train else 0
    n = len(train_arrays["speed"])
    class_weights = (
        segmentation_class_weights(train_arrays["labels"], spec.class_weighting)
        if variant.segmentation and epochs
        else None
    )
    if class_weights is not None:
        class_weights = class_weights.to(spec.device)
    light_weights = light_state_class_weights(
        train_arrays["light_present"], train_arrays["light_green"], spec.light_state_weighting
    )
    if light_weights is not None:
        light_weights = light_weights.to(spec.device)
    with clock.counting():  # a SIGSTOP between batches is not training time
        for epoch in range(len(history), epochs):
            model.train()
            order = torch.randperm(n, generator=torch.Generator().manual_seed(spec.seed * 1000 + epoch)).numpy()
            batches = range(0, n, spec.batch_size)
            # Killed within this epoch: its seeded order and the step's learning rate are those of
            # an unbroken run, so skipping the batches done resumes it exactly.
            done, running = (
                (position["batches"], position["running"]) if position and position["epoch"] == epoch else (0, 0.0)
            )
            bar = tqdm(
                total=len(batches),
                initial=done,
                desc=f"pretrain {variant.name} epoch {epoch + 1}/{epochs}",
                unit="batch",
                leave=False,
            )
            for i in range(done, len(batches)):
                start = batches[i]
                for group in optimiser.param_groups:
                    group["lr"] = spec.learning_rate(epoch * len(batches) + i, epochs * len(batches))
                batch = batch_tensors(
                    train_arrays, order[start : start + spec.batch_size], variant, spec.device, spec.memory_format
                )
                with spec.autocast():
                    out = model(batch["frames"], batch["command"])
                loss = affordance_loss(
                    {k: v.float() for k, v in out.items()}, batch, variant, class_weights, light_weights
                )["total"]
                optimiser.zero_grad(set_to_none=True)
                loss.backward()
                optimiser.step()
                running += loss.item()
                bar.update()
                clock.seconds()  # a reading a batch: a SIGSTOP then drops at most this batch's work from the time
                if (i + 1) % CHECKPOINT_EVERY_BATCHES == 0 and i + 1 < len(batches):
                    position = {"epoch": epoch, "batches": i + 1, "running": running}
                    save_model(path, model, optimiser, history, position, wall_s())
                    checkpointed()
            bar.close()
            history.append(
                {"epoch": epoch + 1, "train_loss": running / len(batches), **evaluate(model, val_arrays, spec=spec)}
            )
            # The last epoch's checkpoint is the encoder: no run resumes from it, so it leaves out
            # Adam's two moments (two thirds of its bytes: 575 MB -> 190 MB at 64x64, measured).
            save_model(path, model, optimiser if epoch + 1 < epochs else None, history, wall_s=wall_s())
            checkpointed()
    if not path.exists():  # the random encoder: its frozen initial weights
        history.append({"epoch": 0, **evaluate(model, val_arrays, spec=spec)})
        save_model(path, model, None, history, wall_s=0.0)  # no supervised phase
    return history


def save_model(
    path: Path,
    model: AffordanceModel,
    optimiser: torch.optim.Optimizer | None = None,
    history: list | None = None,
    position: dict | None = None,
    wall_s: float | None = None,
) -> None:
    """A checkpoint ``load_model`` reads (and ``train`` resumes from, given the optimiser; at
    ``position``, ``{"epoch", "batches", "running"}``, where it stopped within an epoch), with
    the training's seconds so far (``wall_s``, its segments summed; None where unknown): the
    supervised phase's share of Figure 7's hours."""
    weights = {
        k: v.cpu().contiguous() for k, v in model.state_dict().items()
    }  # in the default layout, whatever training's
    sealed.save_torch(
        {
            "model": weights,
            "optimizer": optimiser.state_dict() if optimiser else None,
            "history": history or [],
            "position": position,
            "wall_s": wall_s,
            "signature": _signature(model.resolution, model.variant),
        },
        Path(path),
    )  # a killed run keeps the previous one
