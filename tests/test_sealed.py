"""Sealed cache files: every kind the cache serves refuses corrupt bytes with an error naming
the file, and a write killed half-way leaves a file that still verifies."""

from __future__ import annotations

import os
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from ia_bench import sealed
from ia_bench.affordance.model import AffordanceModel, EncoderVariant
from ia_bench.affordance.probes import Scored, read_scores, save_scores
from ia_bench.affordance.train import load_model, save_model
from ia_bench.pipeline.stages import composed_rl_config
from ia_bench.rl.actions import ActionSet
from ia_bench.rl.apex import Progress
from ia_bench.rl.learner import Learner, make_network
from ia_bench.rl.networks import ConditionalIQN
from ia_bench.rl.replay import PrioritizedReplay
from ia_bench.rl.snapshots import (
    CONFIG,
    Checkpoint,
    load_config,
    load_snapshot,
    save_config,
    save_snapshot,
    signature,
)
from ia_bench.rl.spec import AgentSpec
from ia_bench.sealed import CorruptFile


def corrupt(path, at: int = 100, length: int = 64) -> None:
    """Bytes of 0xff written into the middle of ``path``, as a bad disk or a stray write would."""
    with open(path, "r+b") as handle:
        handle.seek(min(at, max(0, path.stat().st_size - length)))
        handle.write(b"\xff" * length)


def test_a_sealed_file_verifies_and_refuses_changed_missing_or_unrecorded_bytes(tmp_path):
    path = sealed.write(tmp_path / "records.csv", lambda tmp: tmp.write_text("a,b\n1,2\n"))
    assert sealed.verify(path) == path and sealed.is_sealed(path)
    path.write_text("a,b\n1,3\n")  # another write, not through seal
    with pytest.raises(CorruptFile, match="records.csv: its bytes do not match"):
        sealed.verify(path)
    sealed.record(path).unlink()
    with pytest.raises(CorruptFile, match="records.csv: no digest"):
        sealed.verify(path)
    with pytest.raises(FileNotFoundError):
        sealed.verify(tmp_path / "absent.csv")


def test_a_replacement_killed_between_its_renames_leaves_either_file_verifying(tmp_path, monkeypatch):
    path = sealed.write(tmp_path / "checkpoint.pt", lambda tmp: tmp.write_bytes(b"old"))
    real_replace, calls = os.replace, []

    def killed_at_the_file_rename(src, dst):
        calls.append(dst)
        if str(dst) == str(path):
            raise KeyboardInterrupt  # the job dies between the record listing both and the rename
        real_replace(src, dst)

    monkeypatch.setattr(sealed.os, "replace", killed_at_the_file_rename)
    with pytest.raises(KeyboardInterrupt):
        sealed.write(path, lambda tmp: tmp.write_bytes(b"new"))
    monkeypatch.undo()
    assert path.read_bytes() == b"old" and sealed.verify(path) == path  # the previous file, still whole and sealed
    sealed.write(path, lambda tmp: tmp.write_bytes(b"new"))
    assert path.read_bytes() == b"new" and sealed.record(path).read_text().split() == [sealed.sha256(path)]


def test_corrupt_snapshots_and_encoder_checkpoints_are_refused_naming_the_file(tmp_path):
    config = SimpleNamespace(
        actions=ActionSet.preset("steer9"), agent=AgentSpec(hidden=16, branch_hidden=8), torso="explicit", state_size=9
    )  # what a snapshot's signature reads of a run's config
    network = ConditionalIQN(config.actions.n, 9, 16, 8)
    path = save_snapshot(tmp_path, 600, network, config)
    weights, sig = load_snapshot(path, config)
    assert sig == signature(config) and torch.equal(weights["hidden.weight_mu"], network.hidden.weight_mu)
    corrupt(path, at=path.stat().st_size // 2)
    with pytest.raises(CorruptFile, match="snapshot-000000000600.pt"):
        load_snapshot(path, config)

    encoder = tmp_path / "checkpoint.pt"
    save_model(encoder, AffordanceModel(64, EncoderVariant.preset("random")))
    load_model(encoder)
    corrupt(encoder, at=encoder.stat().st_size // 2, length=200_000)
    with pytest.raises(CorruptFile, match="checkpoint.pt"):
        load_model(encoder)


def test_an_agents_config_and_checkpoint_and_an_encoders_probe_scores_refuse_corrupt_bytes(tmp_path):
    """The other files the cache serves, through the functions the stages read them with."""
    config = composed_rl_config(["scale=smoke", "encoder=explicit"], None)
    folder = tmp_path / "agent" / "0123456789abcdef"
    folder.mkdir(parents=True)
    save_config(folder, config)
    assert (load_config(folder).agent, load_config(folder).torso) == (config.agent, config.torso)
    corrupt(folder / CONFIG, at=20, length=4)
    with pytest.raises(CorruptFile, match="config.json"):
        load_config(folder)

    replay = PrioritizedReplay(64, 1, config.state_shape, config.state_dtype, seed=0)
    learner = Learner(make_network(config), replay, config.agent, seed=0)
    checkpoint = Checkpoint(folder, config)
    checkpoint.save(learner, replay, Progress(actor_steps=600))
    assert checkpoint.restore(learner, replay).actor_steps == 600
    corrupt(folder / "checkpoint.pt", at=(folder / "checkpoint.pt").stat().st_size // 2)
    with pytest.raises(CorruptFile, match="checkpoint.pt"):
        checkpoint.restore(learner, replay)

    scores = {"test": {"light_state": Scored(np.array([True, True]), np.array([True, False]), np.array([0, 1]))}}
    probes = tmp_path / "probes.npz"
    save_scores(probes, scores, {"test": "k"}, "fp32")
    assert read_scores(probes, {"test": "k"}, "fp32")["test"]["light_state"].balanced_accuracy() == 0.5
    corrupt(probes, at=probes.stat().st_size // 2, length=16)
    with pytest.raises(CorruptFile, match="probes.npz"):
        read_scores(probes, {"test": "k"}, "fp32")
