"""The supervised phase's stages: collect the affordance dataset, pretrain an encoder variant."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import cv2
import mlflow
import numpy as np
import pandas as pd
import torch
from omegaconf import DictConfig, OmegaConf

from ia_bench import sealed
from ia_bench.affordance.dataset import (
    MANIFEST,
    CollectSpec,
    collect,
    load,
    load_splits,
    pending_shards,
    streamed_stacks,
)
from ia_bench.affordance.features import FrozenEncoder
from ia_bench.affordance.model import EncoderVariant
from ia_bench.affordance.probes import SCORES, as_metrics, linear_scores, save_scores
from ia_bench.affordance.train import CHECKPOINT, OUTPUTS, TrainSpec, confusion_and_samples, evaluate, load_model, train
from ia_bench.camera.samples import colour_labels
from ia_bench.pipeline import cache, termination
from ia_bench.pipeline.tracking import PRETRAIN_WALL, SAMPLE_GRID
from ia_bench.precision import PRECISIONS
from ia_bench.sim.spec import town_spec, traffic_spec
from ia_bench.vocab import SemanticClass

SUMMARY = "summary.json"  # in an encoder entry's outputs/: its epochs and measures, logged on every hit
TEST_SEED_OFFSET = 10_000  # the test set's seed: dataset.seed + this, so it never repeats training shards


def collect_spec(cfg: DictConfig, test: bool = False) -> CollectSpec | None:
    """The dataset's full config (resolved town and traffic specs, so that editing a preset
    changes the cache key); with ``test``, that of the held-out test set from
    ``dataset.test_towns`` (None when there are none)."""
    d = cfg.dataset
    if test and not d.test_towns:
        return None
    camera = {
        **OmegaConf.to_container(cfg.camera, resolve=True),
        "lateral_augment_m": float(d.lateral_augment_m),
        "yaw_augment_deg": float(d.yaw_augment_deg),
        "labels": False,
    }
    towns = tuple(town_spec(t).key() for t in (d.test_towns if test else d.towns))
    spec = CollectSpec(
        towns=towns,
        traffic=traffic_spec(d.traffic).key(),
        camera=camera,
        shards=int(d.test_shards if test else d.shards),
        episodes_per_shard=int(d.episodes_per_shard),
        episode_steps=int(d.episode_steps),
        warmup_steps=int(d.warmup_steps),
        validation_every=int(d.validation_every),
        seed=int(d.seed) + (TEST_SEED_OFFSET if test else 0),
        world_mode=str(d.world_mode),
    )
    spec.validate("dataset.test_towns" if test else "dataset")
    return spec


def collect_stage(datasets: dict[str, tuple[CollectSpec, Path]], workers: int) -> dict[str, float]:
    """Collect (or resume) each dataset: ``{"dataset": ..., "test_dataset": ...}``."""
    metrics = {}
    for name, (spec, folder) in datasets.items():
        with cache.locked(folder):
            todo, damaged = pending_shards(folder, spec)  # every listed shard verified against its digest
            cache.announce(
                "collect",
                folder,
                not todo,
                (folder / MANIFEST).is_file(),
                repaired=f"shards {damaged} missing or failing their digest: written again" if damaged else "",
            )
            manifest = collect(folder, spec, workers)
        mlflow.set_tag(f"{name}_key", folder.name)
        metrics[f"{name}_samples"] = float(sum(e["samples"] for e in manifest["shards"].values()))
        metrics[f"{name}_shards"] = float(len(manifest["shards"]))
    mlflow.log_metrics(metrics)
    return metrics


def pretrain_stage(
    data_folder: Path, test_folder: Path | None, folder: Path, resolution: int, variant: EncoderVariant, spec: TrainSpec
) -> dict[str, float]:
    """Train (or resume) the encoder variant on the dataset, then measure it once (the test
    towns' ``test_*`` metrics, the probes, the confusion matrix, the sample grid) into the
    entry's ``outputs/``; log its epochs, metrics and artifacts (from the cache on a hit)."""
    outputs = folder / OUTPUTS
    test_key = test_folder.name if test_folder is not None else None
    with cache.locked(folder):
        stale = _stale_measures(outputs, test_key)
        cache.announce("pretrain", folder, outputs.is_dir() and not stale, (folder / CHECKPOINT).is_file(), stale)
        if not outputs.is_dir() or stale:
            train_and_measure(data_folder, test_folder, folder, resolution, variant, spec)
    summary = json.loads(sealed.verify(outputs / SUMMARY).read_text())
    # auto resolved
    mlflow.set_tags({"dataset_key": data_folder.name, "encoder_key": folder.name, "pretrain_precision": spec.precision})
    if test_key is not None:
        mlflow.set_tag("test_dataset_key", test_key)
    for entry in summary["history"]:
        mlflow.log_metrics({k: float(v) for k, v in entry.items() if k != "epoch"}, step=int(entry["epoch"]))
    mlflow.log_metrics(summary["metrics"])
    mlflow.log_artifacts(str(outputs))
    return summary["metrics"]


def _stale_measures(outputs: Path, test_key: str | None) -> str:
    """Why the measures in ``outputs/`` are not of the test set ``test_key`` ("" when they are,
    or when there are none yet)."""
    if not outputs.is_dir():
        return ""
    measured = json.loads(sealed.verify(outputs / SUMMARY).read_text()).get("test_dataset_key", "?")
    if measured == test_key:
        return ""
    if measured == "?":  # written before the measures recorded their test set
        return "its test_* measures do not say their test set"
    return f"its test_* measures are of the test set {measured}, not {test_key}"


def train_and_measure(
    data_folder: Path, test_folder: Path | None, folder: Path, resolution: int, variant: EncoderVariant, spec: TrainSpec
) -> None:
    """Write ``outputs/`` whole or not at all (built aside, then renamed). A trained encoder
    is only measured: ``train`` finds its last epoch done."""
    train_arrays, val_arrays = load_splits(data_folder, ("train", "validation")).values()
    history = train(train_arrays, val_arrays, folder, resolution, variant, spec, checkpointed=termination.check)
    # Trained: the probes read the training split's stacks once, in order, so they stream
    # from disk, and the 12.7 GB in memory at the mini scale make room for the features.
    train_arrays["images"] = streamed_stacks(data_folder, "train")
    model, state = load_model(folder / CHECKPOINT, resolution, variant)
    metrics = {k: float(v) for k, v in history[-1].items() if k != "epoch"}
    if state.get("wall_s") is not None:  # the training's seconds (unknown for an encoder trained before they were kept)
        metrics[PRETRAIN_WALL] = float(state["wall_s"])
    splits = {"validation": val_arrays}
    if test_folder is not None:
        splits["test"] = load(test_folder, "all")
        metrics.update(evaluate(model, splits["test"], "test", spec))
    probed = linear_scores(FrozenEncoder(model, PRECISIONS[spec.precision]), train_arrays, splits, "probes")
    metrics.update(as_metrics(probed))
    matrix, shown = confusion_and_samples(model, val_arrays)
    names = [c.name.lower() for c in SemanticClass]
    partial = folder / f"{OUTPUTS}.partial"
    shutil.rmtree(partial, ignore_errors=True)  # a killed job's
    partial.mkdir()
    pd.DataFrame(matrix, index=[f"true_{n}" for n in names], columns=[f"predicted_{n}" for n in names]).to_csv(
        partial / "confusion.csv"
    )
    torch.save({k: v.half() for k, v in model.encoder.state_dict().items()}, partial / "encoder.pt")
    cv2.imwrite(str(partial / SAMPLE_GRID), cv2.cvtColor(sample_grid(shown), cv2.COLOR_RGB2BGR))
    test_key = test_folder.name if test_folder is not None else None
    save_scores(partial / SCORES, probed, {"validation": data_folder.name, "test": test_key}, spec.precision)
    summary = json.dumps({"history": history, "metrics": metrics, "test_dataset_key": test_key}, indent=1)
    sealed.write(partial / SUMMARY, lambda tmp: tmp.write_text(summary))
    # measures of another test set (killed here: measured again next time)
    shutil.rmtree(folder / OUTPUTS, ignore_errors=True)
    os.replace(partial, folder / OUTPUTS)


def sample_grid(shown: dict) -> np.ndarray:
    """Rows of RGB | true labels | predicted labels, the light state true / predicted written on."""
    rows = []
    for k in range(len(shown["rgb"])):
        row = np.hstack(
            [shown["rgb"][k], colour_labels(shown["truth"][k]), colour_labels(shown["predicted"][k])]
        ).copy()
        if shown["light_present"][k]:
            text = (
                f"light {'green' if shown['light_green'][k] else 'red'} / "
                f"{'green' if shown['light_green_predicted'][k] else 'red'}"
            )
            cv2.putText(row, text, (2, 10), cv2.FONT_HERSHEY_SIMPLEX, 0.3, (255, 255, 255), 1, cv2.LINE_AA)
        rows.append(row)
    return np.vstack(rows)
