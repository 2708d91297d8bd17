"""The supervised phase at a tiny scale: training, checkpoints and resume, variants, the
frozen feature API and the probes."""

from __future__ import annotations

import itertools
import math
import shutil
import time
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
import torch
from conftest import CROSS

import ia_bench.affordance.train as training
from ia_bench import sealed
from ia_bench.affordance.dataset import CollectSpec, collect, load
from ia_bench.affordance.features import FrozenEncoder
from ia_bench.affordance.measure import main as measure_main
from ia_bench.affordance.model import AffordanceModel, EncoderVariant, affordance_loss
from ia_bench.affordance.probes import (
    PROBES,
    SCORES,
    Scored,
    as_metrics,
    episode_resamples,
    interval,
    linear_scores,
    obstacle_in_view,
    read_scores,
    save_scores,
    scorable,
    score,
    situation,
    situation_table,
)
from ia_bench.affordance.probes import main as probes_main
from ia_bench.affordance.train import (
    CHECKPOINT,
    OUTPUTS,
    TrainSpec,
    batch_tensors,
    evaluate,
    light_state_class_weights,
    load_model,
    segmentation_class_weights,
    train,
)
from ia_bench.camera.spec import CameraSpec
from ia_bench.config import ConfigError
from ia_bench.pipeline import termination
from ia_bench.pipeline.supervised import train_and_measure
from ia_bench.rl.spec import AgentSpec
from ia_bench.sim.world import LIGHT_TYPES
from ia_bench.vocab import Command, SemanticClass

VARIANTS = ["all", "notl", "noseg", "random", "one_in_one_out", "four_in_one_out", "unet_skip", "predicted_conditional"]
FAST = TrainSpec(epochs=2, batch_size=16, lr=1e-3)


@pytest.fixture(scope="module")
def data_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("data")
    collect(
        folder,
        CollectSpec(
            towns=(CROSS,),
            shards=2,
            episodes_per_shard=2,
            episode_steps=20,
            warmup_steps=10,
            validation_every=2,
            camera={"resolution": 64, "lateral_augment_m": 1.0, "yaw_augment_deg": 10.0},
        ),
    )
    return folder


@pytest.fixture(scope="module")
def data(data_folder):
    return load(data_folder), load(data_folder, "validation")


@pytest.mark.parametrize("name", VARIANTS)
def test_variants_switch_inputs_outputs_and_loss_terms(data, name):
    variant = EncoderVariant.preset(name)
    model = AffordanceModel(64, variant)
    batch = batch_tensors(data[0], np.arange(4), variant)
    assert batch["frames"].shape == (4, 3 * variant.frames_in, 64, 64) and batch["labels"].shape[1] == variant.masks_out
    terms = affordance_loss(model(batch["frames"], batch["command"]), batch, variant)
    assert ("segmentation" in terms) == variant.segmentation
    if not variant.light_state:
        assert "light_state" not in terms
    assert terms["light_presence"] > 0 and torch.isfinite(terms["total"])


def test_inverse_sqrt_class_weights_follow_pixel_frequencies():
    labels = np.full((2, 1, 4, 4), int(SemanticClass.BACKGROUND), dtype=np.uint8)
    labels[0, 0, 0, :2] = SemanticClass.MOVING_OBSTACLE  # 2 of 32 pixels: 16x rarer than background's 30
    weights = segmentation_class_weights(labels, "inverse_sqrt", chunk=1)
    assert weights[SemanticClass.BACKGROUND] == 1.0
    assert weights[SemanticClass.MOVING_OBSTACLE] == pytest.approx(np.sqrt(30 / 2))
    assert segmentation_class_weights(labels, "none") is None


def test_class_weights_make_a_missed_rare_class_cost_more():
    variant = EncoderVariant.preset("all")
    labels = torch.full((1, 1, 4, 4), int(SemanticClass.BACKGROUND))
    labels[0, 0, 0, 0] = SemanticClass.MOVING_OBSTACLE
    logits = torch.zeros(1, 1, len(SemanticClass), 4, 4)
    logits[:, :, SemanticClass.BACKGROUND] = 3.0  # background everywhere: the obstacle pixel is missed
    out = {
        "masks": logits,
        "light_presence": torch.zeros(1, 2),
        "light_state": torch.zeros(1, 2),
        "intersection": torch.zeros(1, 2),
        "regression": torch.zeros(1, 3),
    }
    batch = {
        "labels": labels,
        "light_present": torch.zeros(1, dtype=torch.long),
        "light_green": torch.zeros(1, dtype=torch.long),
        "in_intersection": torch.zeros(1, dtype=torch.long),
        "light_distance": torch.zeros(1),
        "lateral_distance": torch.zeros(1),
        "rotation": torch.zeros(1),
    }
    weights = segmentation_class_weights(labels.numpy().astype(np.uint8), "inverse_sqrt")
    plain = affordance_loss(out, batch, variant)["segmentation"]
    weighted = affordance_loss(out, batch, variant, weights)["segmentation"]
    assert weighted > 1.5 * plain  # (sqrt(15) * 3.2 + 15 * 0.2) / (sqrt(15) + 15) against (3.2 + 15 * 0.2) / 16


def test_cosine_schedule_falls_from_lr_to_zero_and_constant_stays():
    cosine = TrainSpec(lr=1e-3, lr_schedule="cosine")
    rates = [cosine.learning_rate(step, 100) for step in range(101)]
    assert (
        rates[0] == pytest.approx(1e-3)
        and rates[50] == pytest.approx(5e-4)
        and rates[100] == pytest.approx(0.0, abs=1e-12)
    )
    assert all(a >= b for a, b in itertools.pairwise(rates))
    assert TrainSpec(lr=1e-3).learning_rate(70, 100) == 1e-3


def test_the_cache_identity_holds_later_fields_only_where_they_are_set():
    all_losses = EncoderVariant.preset("all")
    assert "class_weighting" not in TrainSpec().trained_by(all_losses) and "lr_schedule" not in TrainSpec().trained_by(
        all_losses
    )
    assert TrainSpec(class_weighting="inverse_sqrt").trained_by(all_losses)["class_weighting"] == "inverse_sqrt"
    assert TrainSpec(device="cuda").trained_by(all_losses) == TrainSpec().trained_by(all_losses)


def test_the_cache_identity_ignores_what_a_variant_does_not_train():
    all_losses, noseg, notl, random = (EncoderVariant.preset(name) for name in ("all", "noseg", "notl", "random"))
    weighted = TrainSpec(class_weighting="inverse_sqrt", light_state_weighting="balanced")
    # no segmentation loss
    assert weighted.trained_by(noseg) == TrainSpec(light_state_weighting="balanced").trained_by(noseg)
    # no light-state loss
    assert weighted.trained_by(notl) == TrainSpec(class_weighting="inverse_sqrt").trained_by(notl)
    assert weighted.trained_by(all_losses) != TrainSpec().trained_by(all_losses)
    # the frozen random encoder: its seed and the measures' precision, nothing of the training
    mini = TrainSpec(epochs=5, lr=5e-4, lr_schedule="cosine", class_weighting="inverse_sqrt", precision="bf16", seed=3)
    assert mini.trained_by(random) == TrainSpec(precision="bf16", seed=3).trained_by(random)
    assert mini.trained_by(random) != TrainSpec(precision="bf16", seed=4).trained_by(random)


def test_the_lateral_weight_scales_the_lateral_term_alone_and_keys_old_encoders_as_before():
    out = {
        "masks": torch.zeros(2, 4, len(SemanticClass), 4, 4),
        "light_presence": torch.zeros(2, 2),
        "light_state": torch.zeros(2, 2),
        "intersection": torch.zeros(2, 2),
        "regression": torch.tensor([[0.0, 0.3, 0.1], [0.0, -2.0, 0.0]]),
    }
    batch = {
        "labels": torch.zeros(2, 4, 4, 4, dtype=torch.long),
        "light_present": torch.zeros(2, dtype=torch.long),
        "light_green": torch.zeros(2, dtype=torch.long),
        "in_intersection": torch.zeros(2, dtype=torch.long),
        "light_distance": torch.zeros(2),
        "lateral_distance": torch.tensor([0.0, 0.5]),
        "rotation": torch.zeros(2),
    }
    paper = affordance_loss(out, batch, EncoderVariant.preset("all"))
    heavy = affordance_loss(out, batch, EncoderVariant(lateral_weight=20.0))
    # smooth L1: quadratic under 1 m, linear above
    assert paper["lateral"] == pytest.approx((0.5 * 0.3**2 + (2.5 - 0.5)) / 2)
    assert heavy["lateral"] == pytest.approx(20 * paper["lateral"])
    assert {k: v for k, v in heavy.items() if k not in ("lateral", "total")} == {
        k: v for k, v in paper.items() if k not in ("lateral", "total")
    }
    assert heavy["total"] == pytest.approx(paper["total"] + 19 * paper["lateral"])
    assert (
        "lateral_weight" not in EncoderVariant().trained_by()
    )  # the encoders trained before the field keep their keys
    assert EncoderVariant(lateral_weight=20.0).trained_by()["lateral_weight"] == 20.0
    with pytest.raises(ConfigError, match="lateral_weight"):
        EncoderVariant(lateral_weight=0.0).validate()


def test_conditional_lane_heads_give_the_frames_command_its_own_lateral_distance_and_rotation(data):
    variant = EncoderVariant.preset("predicted_conditional")
    model = AffordanceModel(64, variant)
    batch = batch_tensors(data[0], np.arange(4), variant)
    command = torch.tensor([Command.LEFT, Command.RIGHT, Command.STRAIGHT, Command.FOLLOW_LANE])
    state = model.encoder(batch["frames"])
    # (4, 1 + 2 * 6): light distance, then a (lateral, rotation) pair per command
    every = model.regression(state.flatten(1))
    picked = model.fc_heads(state, command)["regression"]  # (4, 3)
    for i, c in enumerate(command.tolist()):
        assert torch.equal(picked[i], torch.stack([every[i, 0], every[i, 1 + 2 * c], every[i, 2 + 2 * c]]))
    # the loss trains only the pair of each frame's command
    affordance_loss(model(batch["frames"], command), batch, variant)["total"].backward()
    grad = model.regression[-1].weight.grad.norm(dim=1)[1:].view(len(Command), 2)  # per command: lateral, rotation rows
    trained = set(command.tolist())
    assert all((grad[c] > 0).all() == (c in trained) for c in range(len(Command)))
    # the heads' control reads the pair of the observation's command
    frozen = FrozenEncoder(model.eval())
    stacks = data[0]["images"][:1]
    left, right = (frozen.affordances(stacks, [c])[0]["lateral_distance"] for c in (Command.LEFT, Command.RIGHT))
    assert left != right
    with pytest.raises(ValueError, match="conditional: they need the frames' commands"):
        frozen.affordances(stacks)
    assert "conditional_lane" not in EncoderVariant().trained_by() and variant.trained_by()["conditional_lane"] is True


def test_an_unknown_class_weighting_is_refused():
    with pytest.raises(ConfigError, match="class_weighting"):
        TrainSpec(class_weighting="median").validate()
    with pytest.raises(ConfigError, match="light_state_weighting"):
        TrainSpec(light_state_weighting="inverse").validate()


@pytest.mark.parametrize("native", [True, False])
def test_auto_precision_is_bf16_only_where_the_cpu_computes_in_it_and_is_held_resolved(monkeypatch, native):
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: native)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False)
    expected = "bf16" if native else "fp32"
    spec = TrainSpec.from_dict({"precision": "auto"})
    assert spec.precision == expected and spec.trained_by(EncoderVariant.preset("all"))["precision"] == expected
    assert AgentSpec.from_dict({"encoder_precision": "auto", "encoder_runtime": "torch"}).encoder_precision == expected
    assert TrainSpec(precision="bf16").precision == "bf16"  # a precision set by name runs as set
    with pytest.raises(ConfigError, match="pretrain.precision: must be one of .* or auto"):
        TrainSpec.from_dict({"precision": "bf17"})


def test_balanced_light_state_weights_make_red_and_green_count_alike():
    present = np.array([1, 1, 1, 1, 1, 0, 0])
    green = np.array([0, 0, 0, 1, 0, 1, 1])  # 4 red, 1 green where a light is in view; the rest has no light
    weights = light_state_class_weights(present, green, "balanced")
    assert weights.tolist() == pytest.approx([5 / 8, 5 / 2])
    assert light_state_class_weights(present, green, "none") is None
    # in the loss: a weighted mean, where each state's frames now weigh as much in all
    out = {
        "masks": torch.zeros(5, 4, len(SemanticClass), 4, 4),
        "light_presence": torch.zeros(5, 2),
        "intersection": torch.zeros(5, 2),
        "light_state": torch.tensor([[2.0, 0.0]] * 5),
        "regression": torch.zeros(5, 3),
    }
    batch = {
        "labels": torch.zeros(5, 4, 4, 4, dtype=torch.long),
        "light_present": torch.ones(5, dtype=torch.long),
        "light_green": torch.tensor(green[:5]),
        "in_intersection": torch.zeros(5, dtype=torch.long),
        "light_distance": torch.zeros(5),
        "lateral_distance": torch.zeros(5),
        "rotation": torch.zeros(5),
    }
    variant = EncoderVariant.preset("all")
    red_nll, green_nll = math.log(1 + math.exp(-2.0)), math.log(1 + math.exp(2.0))
    plain = affordance_loss(out, batch, variant)["light_state"]
    balanced = affordance_loss(out, batch, variant, light_state_weights=weights)["light_state"]
    assert plain == pytest.approx(variant.light_weight * (4 * red_nll + green_nll) / 5)
    assert balanced == pytest.approx(variant.light_weight * (red_nll + green_nll) / 2)
    # the encoders trained before the field keep their keys
    assert "light_state_weighting" not in TrainSpec().trained_by(variant)
    assert TrainSpec(light_state_weighting="balanced").trained_by(variant)["light_state_weighting"] == "balanced"


def test_training_learns_and_reports_validation_metrics(data, tmp_path):
    history = train(*data, tmp_path, 64, EncoderVariant.preset("all"), TrainSpec(epochs=3, batch_size=16, lr=1e-3))
    assert [h["epoch"] for h in history] == [1, 2, 3]
    assert history[-1]["train_loss"] < history[0]["train_loss"]
    for key in (
        "val_loss_segmentation",
        "val_miou",
        "val_iou_road",
        "val_light_presence_acc",
        "val_lateral_mae_m",
        "val_rotation_mae_deg",
    ):
        assert key in history[-1]
    lateral, rotation = (
        data[1]["lateral_distance"],
        data[1]["rotation"],
    )  # the best constant guess's errors, beside the heads'
    assert history[-1]["val_lateral_mae_constant_m"] == pytest.approx(
        np.abs(lateral - np.median(lateral)).mean(), rel=1e-6
    )
    assert history[-1]["val_lateral_mae_constant_m"] > 0.05  # the augmentation spreads the labels
    assert history[-1]["val_rotation_mae_constant_deg"] == pytest.approx(
        np.degrees(np.abs(rotation - np.median(rotation)).mean()), rel=1e-6
    )
    assert (tmp_path / CHECKPOINT).is_file()


def test_light_state_accuracy_is_also_reported_per_light_placement(data):
    """US (far side) and EU (stop line) lights apart: together they make the overall accuracy."""
    arrays = dict(data[1])
    present = np.flatnonzero(arrays["light_present"] > 0)
    assert len(present) >= 4
    arrays["light_type"] = np.where(arrays["light_present"] > 0, LIGHT_TYPES["us"], LIGHT_TYPES["none"])
    arrays["light_type"][present[::2]] = LIGHT_TYPES["eu"]
    arrays["light_green"] = arrays["light_green"].copy()
    # both states, whatever the model reads
    arrays["light_green"][present[::3]] = 1 - arrays["light_green"][present[::3]]
    torch.manual_seed(0)
    metrics = evaluate(AffordanceModel(64, EncoderVariant.preset("all")), arrays)
    n_eu, n_us = len(present[::2]), len(present) - len(present[::2])
    assert metrics["val_light_state_acc_eu"] * n_eu + metrics["val_light_state_acc_us"] * n_us == pytest.approx(
        metrics["val_light_state_acc"] * len(present)
    )
    arrays["light_type"] = np.where(arrays["light_present"] > 0, LIGHT_TYPES["us"], LIGHT_TYPES["none"])
    us_only = evaluate(AffordanceModel(64, EncoderVariant.preset("all")), arrays)
    assert (
        "val_light_state_acc_eu" not in us_only and us_only["val_light_state_acc_us"] == us_only["val_light_state_acc"]
    )


def test_the_lateral_and_rotation_errors_are_also_reported_in_lanes_and_in_intersections(data):
    """The connectors' frames apart (their reference is the route's turn): the two make the overall error."""
    arrays = dict(data[1])
    inside = np.zeros(len(arrays["speed"]))
    inside[::3] = 1  # a third of the frames, whatever the town gave
    arrays["in_intersection"] = inside
    torch.manual_seed(0)
    model = AffordanceModel(64, EncoderVariant.preset("all"))
    metrics = evaluate(model, arrays, "")
    share = inside.mean()
    for name, unit in (("lateral", "m"), ("rotation", "deg")):
        assert (1 - share) * metrics[f"{name}_mae_lane_{unit}"] + share * metrics[
            f"{name}_mae_intersection_{unit}"
        ] == pytest.approx(metrics[f"{name}_mae_{unit}"])
    lateral = arrays["lateral_distance"][inside > 0.5]
    assert metrics["lateral_mae_constant_intersection_m"] == pytest.approx(np.abs(lateral - np.median(lateral)).mean())
    # per turn command: the intersection's frames of each, beside the guess that knows the command
    arrays["command"] = np.full(len(inside), int(Command.FOLLOW_LANE))
    arrays["command"][inside > 0.5] = np.resize([Command.LEFT, Command.RIGHT, Command.STRAIGHT], int(inside.sum()))
    turns = evaluate(model, arrays, "")
    for name, unit in (("lateral", "m"), ("rotation", "deg")):
        parts = [
            (
                np.mean((inside > 0.5) & (arrays["command"] == c)),
                turns[f"{name}_mae_intersection_{c.name.lower()}_{unit}"],
            )
            for c in (Command.LEFT, Command.RIGHT, Command.STRAIGHT)
        ]
        assert sum(w * e for w, e in parts) / sum(w for w, _ in parts) == pytest.approx(
            turns[f"{name}_mae_intersection_{unit}"]
        )
    right = arrays["lateral_distance"][(inside > 0.5) & (arrays["command"] == Command.RIGHT)]
    assert turns["lateral_mae_constant_intersection_right_m"] == pytest.approx(np.abs(right - np.median(right)).mean())
    outside = evaluate(model, {**arrays, "in_intersection": np.zeros_like(inside)}, "")
    within = evaluate(model, {**arrays, "in_intersection": np.ones_like(inside)}, "")
    assert "lateral_mae_intersection_m" not in outside and "lateral_mae_lane_m" not in within
    # each frame's guess is right in one
    assert outside["intersection_acc"] + within["intersection_acc"] == pytest.approx(1.0)


# The mini scale's precision: bf16 where the CPU computes in it, whose weights then train in the
# channels-last layout; fp32 elsewhere, where emulated bf16 made these resumes 7 of the suite's
# 23 minutes (an AVX2 CPU, measured).
RESUMED = replace(FAST, precision="auto")


@pytest.fixture(scope="module")
def uninterrupted(data, tmp_path_factory):
    """What a `noseg` run under RESUMED ends with, never killed: what the resumed runs must end with."""
    return train(*data, tmp_path_factory.mktemp("uninterrupted"), 64, EncoderVariant.preset("noseg"), RESUMED)


def test_a_killed_run_resumes_from_its_last_epoch(data, uninterrupted, tmp_path, monkeypatch):
    """Killed in its second epoch, a run resumes from the first epoch's weights and Adam moments
    and ends where an uninterrupted run does; the final checkpoint leaves the moments out."""
    spec = RESUMED
    measured, evaluate = [], training.evaluate

    def killed_in_epoch_2(*args, **kwargs):
        if measured:
            raise KeyboardInterrupt
        measured.append(evaluate(*args, **kwargs))
        return measured[-1]

    with monkeypatch.context() as patch:
        patch.setattr(training, "evaluate", killed_in_epoch_2)
        with pytest.raises(KeyboardInterrupt):
            train(*data, tmp_path / "killed", 64, EncoderVariant.preset("noseg"), spec)
    assert torch.load(tmp_path / "killed" / CHECKPOINT, weights_only=False)["optimizer"] is not None
    resumed = train(*data, tmp_path / "killed", 64, EncoderVariant.preset("noseg"), spec)
    assert len(measured) == 1 and {k: resumed[0][k] for k in measured[0]} == measured[0]  # epoch 1 is not redone
    assert resumed == uninterrupted
    assert torch.load(tmp_path / "killed" / CHECKPOINT, weights_only=False)["optimizer"] is None
    # saved in the default layout
    assert all(p.is_contiguous() for p in load_model(tmp_path / "killed" / CHECKPOINT)[0].parameters())


def _kill_after_first_batch_checkpoint(data, folder, variant, spec, monkeypatch) -> None:
    """Train with a checkpoint every 2 batches, killed just after the first (batch 2 of epoch 1)."""
    monkeypatch.setattr(training, "CHECKPOINT_EVERY_BATCHES", 2)
    save = training.save_model

    def killed_after_first_checkpoint(*args, **kwargs):
        save(*args, **kwargs)
        raise KeyboardInterrupt

    with monkeypatch.context() as patch:
        patch.setattr(training, "save_model", killed_after_first_checkpoint)
        with pytest.raises(KeyboardInterrupt):
            train(*data, folder, 64, variant, spec)


def test_a_run_killed_within_an_epoch_resumes_at_its_last_batch_checkpoint(data, uninterrupted, tmp_path, monkeypatch):
    """The mini preset trains one epoch: killed after a mid-epoch checkpoint, a run redoes
    none of the batches before it and ends where an uninterrupted run does (one that never
    checkpointed within an epoch: the checkpoints change nothing)."""
    variant, spec = EncoderVariant.preset("noseg"), RESUMED
    _kill_after_first_batch_checkpoint(data, tmp_path / "killed", variant, spec, monkeypatch)
    position = torch.load(tmp_path / "killed" / CHECKPOINT, weights_only=False)["position"]
    assert (position["epoch"], position["batches"]) == (0, 2)
    batches, learning_rate = [], TrainSpec.learning_rate  # asked once per training batch
    monkeypatch.setattr(
        TrainSpec, "learning_rate", lambda self, step, steps: batches.append(step) or learning_rate(self, step, steps)
    )
    resumed = train(*data, tmp_path / "killed", 64, variant, spec)
    per_epoch = math.ceil(len(data[0]["speed"]) / spec.batch_size)
    # epoch 1's first two batches are not redone
    assert per_epoch >= 3 and batches == list(range(2, spec.epochs * per_epoch))
    assert resumed == uninterrupted


def test_a_checkpoint_keeps_the_trainings_seconds_summed_over_its_segments(data, tmp_path, monkeypatch):
    """Resumed, a run's seconds go on from the killed run's; resumed from a checkpoint of before
    they were kept, they stay unknown rather than count the last segment alone."""
    variant, spec = EncoderVariant.preset("noseg"), replace(FAST, epochs=1)
    _kill_after_first_batch_checkpoint(data, tmp_path / "killed", variant, spec, monkeypatch)
    killed = sealed.load_torch(tmp_path / "killed" / CHECKPOINT)
    assert killed["wall_s"] > 0
    shutil.copytree(tmp_path / "killed", tmp_path / "older")
    sealed.save_torch({k: v for k, v in killed.items() if k != "wall_s"}, tmp_path / "older" / CHECKPOINT)
    before_s = 1000.0  # as if the first segment had run that long: the sum stands out from the last segment alone
    sealed.save_torch({**killed, "wall_s": before_s}, tmp_path / "killed" / CHECKPOINT)
    began = time.perf_counter()
    train(*data, tmp_path / "killed", 64, variant, spec)
    segment = time.perf_counter() - began
    train(*data, tmp_path / "older", 64, variant, spec)
    resumed, older = (sealed.load_torch(tmp_path / n / CHECKPOINT)["wall_s"] for n in ("killed", "older"))
    assert before_s < resumed <= before_s + segment and older is None


def test_a_dropped_sigterm_stops_the_pretrain_stage_at_its_next_checkpoint(
    data_folder, tmp_path, monkeypatch, sigterm_dropped
):
    """No batch is lost: it stops just after a checkpoint is written, where a rerun resumes."""
    monkeypatch.setattr(training, "CHECKPOINT_EVERY_BATCHES", 2)
    with pytest.raises(termination.Terminated):
        train_and_measure(data_folder, None, tmp_path, 64, EncoderVariant.preset("noseg"), FAST)
    position = torch.load(tmp_path / CHECKPOINT, weights_only=False)["position"]
    assert (position["epoch"], position["batches"]) == (0, 2) and not (tmp_path / OUTPUTS).exists()


def test_a_checkpoint_of_another_architecture_is_refused(data, tmp_path):
    train(*data, tmp_path, 64, EncoderVariant.preset("random"), FAST)
    with pytest.raises(ConfigError, match="checkpoint.pt: a checkpoint of another architecture"):
        train(*data, tmp_path, 64, EncoderVariant.preset("noseg"), FAST)
    with pytest.raises(FileNotFoundError, match="no such encoder checkpoint"):
        load_model(tmp_path / "missing.pt")


def test_the_random_encoder_is_never_trained(data, tmp_path):
    history = train(*data, tmp_path, 64, EncoderVariant.preset("random"), FAST)
    assert [h["epoch"] for h in history] == [0]
    torch.manual_seed(FAST.seed)
    fresh = AffordanceModel(64, EncoderVariant.preset("random"))
    saved, _ = load_model(tmp_path / CHECKPOINT)
    for a, b in zip(fresh.encoder.parameters(), saved.encoder.parameters()):
        assert torch.equal(a, b)


@pytest.fixture(scope="module")
def trained(data, tmp_path_factory):
    """An `all` encoder's folder, one epoch on the tiny data."""
    folder = tmp_path_factory.mktemp("encoder")
    train(*data, folder, 64, EncoderVariant.preset("all"), TrainSpec(epochs=1, batch_size=16, lr=1e-3))
    return folder


def test_frozen_features_and_probes(data, trained):
    encoder = FrozenEncoder(trained / CHECKPOINT)
    stacks = data[0]["images"][:6]
    features = encoder.features(stacks, batch_size=4)
    assert features.shape == (6, 8192) and features.dtype == np.float32
    assert np.array_equal(features, encoder.features(stacks))  # eval mode: deterministic
    assert not any(p.requires_grad for p in encoder.encoder.parameters())
    low = FrozenEncoder(trained / CHECKPOINT, dtype=torch.bfloat16).features(stacks)
    assert np.allclose(low, features, rtol=0.1, atol=0.1 * np.abs(features).max())
    # a decoder that says "road" for the older frames' masks and "moving obstacle" for the current one's
    with torch.no_grad():
        out = encoder.model.decoder.out
        out.weight.zero_(), out.bias.zero_()
        out.bias.view(4, len(SemanticClass))[:-1, SemanticClass.ROAD] = 1.0
        out.bias.view(4, len(SemanticClass))[-1, SemanticClass.MOVING_OBSTACLE] = 1.0
    seen = encoder.current_labels(stacks, batch_size=4)
    assert seen.shape == (6, 64, 64) and seen.dtype == np.uint8 and (seen == SemanticClass.MOVING_OBSTACLE).all()
    assert obstacle_in_view(seen).all()
    with pytest.raises(ValueError, match="'noseg' encoder has no segmentation decoder"):
        FrozenEncoder(AffordanceModel(64, EncoderVariant.preset("noseg"))).current_labels(stacks)
    results = as_metrics(linear_scores(encoder, data[0], {"validation": data[1], "test": data[0]}, "probes"))
    labels = {name: label[frames] for name, (frames, label) in ((n, select(data[1])) for n, select in PROBES.items())}
    two_classes = {name for name, label in labels.items() if label.any() and not label.all()}
    assert {k.removeprefix("probe_") for k in results if k.startswith("probe_")} == two_classes  # on validation
    assert all(0.0 <= v <= 1.0 for v in results.values())
    assert results["test_probe_obstacle_ahead"] > 0.5  # scored on its own training data, a fit probe beats chance


def test_the_probes_command_pairs_encoders_on_the_same_resampled_episodes(data_folder, trained, capsys):
    probes_main(
        [str(data_folder), str(trained), str(trained), "--test", str(data_folder), "--samples", "50", "--decoder"]
    )
    lines = capsys.readouterr().out.splitlines()[1:]
    decoder = [
        line for line in lines if line.split()[1] == "decoder"
    ]  # after each encoder's probes: its decoder's reading
    assert [line.split()[2:4] for line in decoder] == 2 * [
        ["validation", "obstacle_in_view:"],
        ["test", "obstacle_in_view:"],
    ]
    assert all(f"vs {trained.name} " in line for line in decoder)  # paired with the encoder's own linear probe
    lines = [line for line in lines if line not in decoder]
    assert {line.split()[1] for line in lines} == {"validation", "test"}
    by_source = {
        source: [line for line in lines if line.split()[0] == source] for source in ("situation", trained.name)
    }
    situation, encoders = by_source["situation"], by_source[trained.name]
    assert len(situation) + len(encoders) == len(lines) and len(encoders) == 2 * len(situation)
    scored = [line for line in situation if "not scored" not in line]
    assert scored and all(" vs " not in line for line in scored)  # the baseline comes first, against nothing
    first, second = encoders[: len(encoders) // 2], encoders[len(encoders) // 2 :]
    assert [line.split(":")[0] for line in first if "not scored" in line] == [
        line.split(":")[0] for line in second if "not scored" in line
    ]
    first, second = (
        [line for line in first if "not scored" not in line],
        [line for line in second if "not scored" not in line],
    )
    assert all("vs situation" in line and f"vs {trained.name}" not in line for line in first)
    # an encoder against itself, paired: exactly 0
    assert all(f"vs {trained.name} +0.000 [+0.000, +0.000]" in line for line in second)
    with pytest.raises(SystemExit):
        probes_main([str(data_folder), str(data_folder)])  # a dataset is not an encoder folder
    assert "no checkpoint.pt; not an encoder folder" in capsys.readouterr().err


def test_the_probes_command_reads_the_pretrain_stage_predictions_of_the_same_data(
    data_folder, trained, tmp_path, capsys
):
    """Saved predictions stand for probing again only where they are of the same datasets,
    precision and probe labels: an encoder whose saved probe says "green" to every light gets
    that probe's chance score, 0.5; saved for another dataset, it is probed again."""
    arrays = {"validation": load(data_folder, "validation"), "test": load(data_folder, "all")}
    keys = {"validation": data_folder.name, "test": data_folder.name}
    probed = linear_scores(FrozenEncoder(trained / CHECKPOINT), load(data_folder), arrays, "probes")
    assert "light_state" in probed["validation"]  # the tiny data's validation split has lights of both states
    always_green = {
        split: {
            **scored,
            "light_state": Scored(
                np.ones_like(scored["light_state"].label), scored["light_state"].label, scored["light_state"].episode
            ),
        }
        for split, scored in probed.items()
    }
    encoder = tmp_path / "encoder"
    (encoder / OUTPUTS).mkdir(parents=True)
    for name in (CHECKPOINT, sealed.record(trained / CHECKPOINT).name):  # the checkpoint and its digest
        (encoder / name).symlink_to(trained / name)
    save_scores(encoder / OUTPUTS / SCORES, always_green, keys, "fp32")
    assert read_scores(encoder / OUTPUTS / SCORES, keys, "bf16") is None
    assert read_scores(encoder / OUTPUTS / SCORES, {**keys, "test": "another"}, "fp32") is None
    read = read_scores(encoder / OUTPUTS / SCORES, keys, "fp32")
    assert all(
        np.array_equal(read[split][n].predicted, always_green[split][n].predicted)
        for split in keys
        for n in probed[split]
    )

    def light_lines(*encoders):
        probes_main([str(data_folder), *map(str, encoders), "--test", str(data_folder), "--samples", "20"])
        out = capsys.readouterr()
        lines = [
            line
            for line in out.out.splitlines()[1:]
            if line.split()[:3] == [encoder.name, "validation", "light_state:"]
        ]
        return lines, out.err

    lines, err = light_lines(encoder)
    assert "encoder: the pretrain stage predictions" in err and len(lines) == 1 and "light_state: 0.500 [" in lines[0]
    save_scores(encoder / OUTPUTS / SCORES, always_green, {**keys, "validation": "another"}, "fp32")
    lines, err = light_lines(encoder)
    assert "encoder: probed again" in err
    assert f"light_state: {probed['validation']['light_state'].balanced_accuracy():.3f} [" in lines[0]


def test_the_probes_command_pools_the_trainings_of_a_variant(data_folder, trained, tmp_path, capsys):
    """Two trainings of `all`, saved as always saying yes (0.5 on every probe) and always
    right (1.0), pool to 0.75 on every resampled draw, with their range; an untrained `noseg`
    is paired with that mean. One training of each variant prints no pooled lines."""
    arrays = {"validation": load(data_folder, "validation"), "test": load(data_folder, "all")}
    keys = {"validation": data_folder.name, "test": data_folder.name}

    def predicting(answer):  # {split: {probe: Scored}}, answer(label) the prediction
        return {
            split: {
                name: Scored(answer(label), label, a["episode"][frames])
                for name, (frames, label) in scorable(a).items()
            }
            for split, a in arrays.items()
        }

    folders = {name: tmp_path / name for name in ("yes", "right", "noseg")}
    for name, answer in (("yes", np.ones_like), ("right", np.copy)):
        (folders[name] / OUTPUTS).mkdir(parents=True)
        for file in (CHECKPOINT, sealed.record(trained / CHECKPOINT).name):  # the checkpoint and its digest
            (folders[name] / file).symlink_to(trained / file)
        save_scores(folders[name] / OUTPUTS / SCORES, predicting(answer), keys, "fp32")
    folders["noseg"].mkdir()
    training.save_model(folders["noseg"] / CHECKPOINT, AffordanceModel(64, EncoderVariant.preset("noseg")))

    def probe_lines(*names):
        probes_main(
            [str(data_folder), *(str(folders[n]) for n in names), "--test", str(data_folder), "--samples", "20"]
        )
        return capsys.readouterr().out.splitlines()

    assert not any(line.startswith("by variant") for line in probe_lines("yes", "noseg"))
    lines = probe_lines("yes", "right", "noseg")
    header = lines.index(next(line for line in lines if line.startswith("by variant")))
    lines, pooled = lines[:header], lines[header + 1 :]
    alls = [line for line in pooled if line.split()[:2] == ["all", "x2"] and "not scored" not in line]
    assert alls and all(
        ": 0.750 [0.750, 0.750]" in line and line.endswith("trainings 0.500..1.000") and " vs " not in line
        for line in alls
    )
    for line in (line for line in pooled if line.split()[:2] == ["noseg", "x1"] and "not scored" not in line):
        split, probe = line.split()[2:4]
        alone = next(a for a in lines if a.split()[:3] == ["noseg", split, probe])
        assert float(line.split("vs all x2 ")[1].split()[0]) == pytest.approx(
            float(alone.split()[3]) - 0.75, abs=1.1e-3
        )
        assert "trainings" not in line  # one training: no range
    assert len(pooled) == 2 * len([line for line in lines if line.split()[0] == "noseg"])


def test_the_measure_command_scores_every_encoder_on_every_dataset_as_the_pretrain_stage(
    data_folder, data, trained, tmp_path, capsys
):
    table = tmp_path / "heads.csv"
    measure_main([str(trained), str(trained), "--data", str(data_folder), "--split", "validation", "--csv", str(table)])
    rows = pd.read_csv(table)
    expected = evaluate(load_model(trained / CHECKPOINT)[0], data[1], "val")
    assert (
        len(rows) == 2
        and rows["frames"].eq(len(data[1]["speed"])).all()
        and rows["weathers"].eq(CameraSpec.weathers).all()
    )
    for name in ("miou_static", "lateral_mae_m", "rotation_mae_deg"):
        assert rows[name].tolist() == pytest.approx(2 * [expected[f"val_{name}"]])
    assert trained.name in capsys.readouterr().out
    for argv, message in (
        ([str(data_folder), "--data", str(data_folder)], "not an encoder folder"),
        ([str(trained), "--data", str(trained)], "not a dataset folder"),
    ):
        with pytest.raises(SystemExit):
            measure_main(argv)
        assert message in capsys.readouterr().err


def test_the_situation_baseline_is_a_table_of_the_label_by_speed_and_light():
    rng = np.random.default_rng(0)
    n = 20_000  # every cell is seen in training
    arrays = {
        "speed": rng.uniform(0, 12, n),
        "light_present": (rng.random(n) < 0.6).astype(float),
        "light_green": (rng.random(n) < 0.3).astype(float),
        "light_distance": rng.uniform(0, 45, n),
        "in_intersection": (rng.random(n) < 0.1).astype(float),
    }
    cells = situation(arrays)
    assert cells.shape == (n, 1) and len(np.unique(cells)) > 50  # 5 speeds x (1 + 4 distances x 2 states) x 2
    queued = (arrays["speed"] < 0.5) | (
        (arrays["light_present"] > 0.5) & (arrays["light_green"] < 0.5) & (arrays["light_distance"] > 20)
    )
    train, held_out = slice(0, n // 2), slice(n // 2, n)
    table = situation_table(cells[train], queued[train])
    assert Scored(table(cells[held_out]), queued[held_out], np.zeros(n // 2, int)).balanced_accuracy() == pytest.approx(
        1.0
    )
    unseen = rng.random(n) < 0.3  # a label that the situation does not determine: chance
    table = situation_table(cells[train], unseen[train])
    assert abs(Scored(table(cells[held_out]), unseen[held_out], np.zeros(n // 2, int)).balanced_accuracy() - 0.5) < 0.05
    # the light-state probe's baseline cannot read the state
    assert not np.array_equal(situation(arrays, light_state=False), cells)
    assert len(np.unique(situation(arrays, light_state=False))) < len(np.unique(cells))


def test_the_probe_interval_resamples_whole_episodes():
    episodes = np.repeat(np.arange(10), 50)
    correct = episodes < 5  # right on every frame of 5 episodes, wrong on every frame of the other 5
    label = np.tile([False, True], 250)
    scored = Scored(np.where(correct, label, ~label), label, episodes)
    assert scored.balanced_accuracy() == pytest.approx(0.5)
    draws = episode_resamples(episodes, 200)
    # whole episodes
    assert all(len(d) == 500 and np.all(np.bincount(episodes[d], minlength=10) % 50 == 0) for d in draws)
    low, high = interval([scored.balanced_accuracy(d) for d in draws])
    assert low < 0.35 and high > 0.65  # 10 episodes say little; resampling frames would claim +-0.03


def test_a_split_with_one_class_of_a_probe_is_not_scored():
    """Measured: the mini data's validation frames without a light in view hold no obstacle, and
    a 'balanced accuracy' there was the negatives' recall alone."""
    label = np.array([False, False, True, True])
    assert Scored(np.array([False, True, True, True]), label, np.zeros(4, int)).balanced_accuracy() == pytest.approx(
        0.75
    )
    assert np.isnan(Scored(np.array([False, True]), np.array([False, False]), np.zeros(2, int)).balanced_accuracy())
    split = {
        "light_present": np.zeros(4),
        "light_green": np.zeros(4),
        "obstacle_distance": np.full(4, 50.0),
        "episode": np.zeros(4, int),
        "speed": np.zeros(4),
    }
    always = {name: (lambda x: np.zeros(len(x), dtype=bool)) for name in ("light_state", "obstacle_ahead")}
    assert (
        score(always, lambda _: np.zeros((4, 3)), split) == {}
    )  # no light in view; no obstacle: neither probe has two classes
