"""The affordance dataset: shards and manifest, resume, corruption, split by episode."""

from __future__ import annotations

import json
import subprocess
import sys

import mlflow
import numpy as np
import pytest
from conftest import CROSS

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
from ia_bench.config import ConfigError
from ia_bench.pipeline.supervised import collect_stage
from ia_bench.sim.idm import FAR
from ia_bench.vocab import SemanticClass

SPEC = CollectSpec(
    towns=(CROSS,),
    shards=3,
    episodes_per_shard=2,
    episode_steps=15,
    warmup_steps=4,
    validation_every=3,
    camera={"resolution": 64, "lateral_augment_m": 1.0, "yaw_augment_deg": 10.0},
)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    folder = tmp_path_factory.mktemp("dataset")
    return folder, collect(folder, SPEC)


def test_samples_hold_stacks_masks_and_affordances(dataset):
    folder, manifest = dataset
    train = load(folder)
    assert train["images"].shape[1:] == (4, 64, 64, 3) and train["images"].dtype == np.uint8
    assert train["labels"].shape[1:] == (4, 64, 64) and train["labels"].max() < len(SemanticClass)
    assert len(train["speed"]) == len(train["images"]) == len(train["command"])
    assert sum(e["samples"] for e in manifest["shards"].values()) == len(train["speed"]) + len(
        load(folder, "validation")["speed"]
    )


def test_split_is_by_episode(dataset):
    folder, _ = dataset
    train, validation = load(folder), load(folder, "validation")
    assert len(validation["speed"]) > 0
    assert not set(train["episode"].tolist()) & set(validation["episode"].tolist())


def test_a_split_holds_its_shards_samples_in_shard_order(dataset):
    folder, manifest = dataset
    shards = [np.load(folder / manifest["shards"][str(k)]["file"]) for k in range(SPEC.shards)]
    splits = load_splits(folder, ("all", "validation", "train"))  # one pass over the shards
    for name in ("images", "labels", "speed", "episode"):
        assert np.array_equal(splits["all"][name], np.concatenate([shard[name] for shard in shards]))
        assert np.array_equal(
            splits["validation"][name], np.concatenate([shard[name][shard["validation"]] for shard in shards])
        )
        assert np.array_equal(
            splits["train"][name], np.concatenate([shard[name][~shard["validation"]] for shard in shards])
        )
        assert np.array_equal(load(folder, "validation")[name], splits["validation"][name])
    assert set(load(folder, without=("images", "labels"))) == set(splits["train"]) - {"images", "labels"}


def test_streamed_stacks_read_as_the_loaded_split(dataset):
    folder, manifest = dataset
    loaded, streamed = load(folder, "all")["images"], streamed_stacks(folder, "all")
    per_shard = [len(np.load(folder / manifest["shards"][str(k)]["file"])["validation"]) for k in range(SPEC.shards)]
    assert len(streamed) == len(loaded) == sum(per_shard)
    # the end of shard 0, all of shard 1, the start of shard 2
    across = slice(per_shard[0] - 1, per_shard[0] + per_shard[1] + 1)
    for part in (slice(0, 2), across, slice(len(loaded) - 1, None), slice(None), slice(1, 1)):
        assert np.array_equal(streamed[part], loaded[part])
    with pytest.raises(IndexError, match="contiguous"):
        streamed[::2]
    validation = load(folder, "validation")["images"]  # its last shard holds none of the split
    assert np.array_equal(streamed_stacks(folder, "validation")[:], validation) and len(validation) > 0


def _copied(folder, copy):
    """The dataset ``folder`` copied file by file to ``copy``, to damage without touching the original."""
    copy.mkdir()
    for path in folder.iterdir():
        (copy / path.name).write_bytes(path.read_bytes())
    return copy


def test_a_corrupt_shard_is_detected_and_rewritten_identically(dataset, tmp_path):
    folder, manifest = dataset
    copy = _copied(folder, tmp_path / "copy")
    shard = copy / manifest["shards"]["1"]["file"]
    shard.write_bytes(shard.read_bytes()[: shard.stat().st_size // 2])  # a half-written file
    with pytest.raises(ConfigError, match="shard-00001.npz: missing or corrupt"):
        load(copy)
    assert pending_shards(copy, SPEC) == ([1], [1])  # what the collect stage announces as repaired
    again = collect(copy, SPEC)
    assert again["shards"]["1"]["sha256"] == manifest["shards"]["1"]["sha256"]  # same seed, same shard
    assert np.array_equal(load(copy)["images"], load(folder)["images"])


def test_the_collect_stage_says_and_tags_that_it_repaired_a_damaged_shard(dataset, tmp_path, capsys):
    """Not "from the cache" with ``cache_collect=hit``, as a truncated shard was once rebuilt."""
    folder, manifest = dataset
    copy = _copied(folder, tmp_path / "copy")
    shard = copy / manifest["shards"]["1"]["file"]
    shard.write_bytes(shard.read_bytes()[:100])
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    with mlflow.start_run() as run:
        collect_stage({"dataset": (SPEC, copy)}, workers=1)
    said = capsys.readouterr().err
    assert f"{copy.name} repaired (shards [1] missing or failing their digest: written again)" in said
    assert mlflow.get_run(run.info.run_id).data.tags["cache_collect"] == "repaired"
    assert np.array_equal(load(copy)["images"], load(folder)["images"])


def test_a_shard_is_hashed_once_a_process_until_its_file_is_written(dataset, tmp_path, monkeypatch):
    folder, manifest = dataset
    copy = _copied(folder, tmp_path / "copy")
    hashed, digest = [], sealed._digest
    monkeypatch.setattr(sealed, "_digest", lambda path: hashed.append(path.name) or digest(path))
    load(copy)
    assert sorted(hashed) == sorted(entry["file"] for entry in manifest["shards"].values())
    hashed.clear()
    (
        load(copy, "validation"),
        streamed_stacks(copy),
        collect(copy, SPEC),
    )  # the pretrain stage's reads, and a finished collection's check
    assert hashed == []
    shard = copy / manifest["shards"]["1"]["file"]
    content = bytearray(shard.read_bytes())
    content[len(content) // 2] ^= 0xFF  # one byte flipped in place: the same file, the same size
    shard.write_bytes(bytes(content))
    with pytest.raises(ConfigError, match="shard-00001.npz: missing or corrupt"):
        load(copy)
    assert hashed == [shard.name]


def test_worker_processes_write_the_same_shards(dataset, tmp_path):
    _, manifest = dataset
    parallel = collect(tmp_path / "parallel", SPEC, workers=2)
    assert parallel["shards"] == manifest["shards"]  # files, sizes and checksums: each shard is seeded on its own


def test_worker_processes_end_quietly_under_the_apps_sigterm_handler(tmp_path):
    """The app raises on SIGTERM; the pool's workers, forked with that handler, must not: the
    pool ends them with SIGTERM when its work is done (each printed a traceback, and a worker
    raising while it held the task queue's lock could hang the teardown)."""
    script = f"""
from dataclasses import asdict
from ia_bench.affordance.dataset import CollectSpec, collect
from ia_bench.pipeline import termination
from ia_bench.sim.spec import town_spec
termination.install()
spec = CollectSpec(towns=(asdict(town_spec("town02")),), shards=2, episodes_per_shard=1, episode_steps=3,
                   warmup_steps=1, validation_every=2, camera={{"resolution": 64}})
collect({str(tmp_path)!r}, spec, workers=2)
collect({str(tmp_path)!r}, spec, workers=2)  # nothing to do: idle workers, ended at once
print("collected", flush=True)
"""
    done = subprocess.run([sys.executable, "-c", script], check=False, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and "collected" in done.stdout, done.stderr
    assert "Traceback" not in done.stderr and "Terminated" not in done.stderr


def test_an_interrupted_collection_resumes_where_it_stopped(dataset, tmp_path):
    _folder, manifest = dataset
    partial = tmp_path / "partial"
    small = CollectSpec(**{**SPEC.as_dict(), "towns": SPEC.towns})
    collect(partial, small)
    kept = json.loads((partial / MANIFEST).read_text())
    del kept["shards"]["2"]  # as if killed before the last shard was recorded
    (partial / MANIFEST).write_text(json.dumps(kept))
    first = (partial / "shard-00000.npz").stat().st_mtime_ns
    with pytest.raises(ConfigError, match="2 of 3 shards"):
        load(partial)
    resumed = collect(partial, small)
    assert (partial / "shard-00000.npz").stat().st_mtime_ns == first  # finished shards are not redone
    assert resumed["shards"] == manifest["shards"]


def test_another_config_never_overwrites_a_dataset(dataset):
    folder, _ = dataset
    with pytest.raises(ConfigError, match="another config"):
        collect(folder, CollectSpec(**{**SPEC.as_dict(), "towns": SPEC.towns, "seed": 9}))
    with pytest.raises(FileNotFoundError, match="collect the dataset first"):
        load(folder / "nowhere")


def test_the_evaluation_world_adds_its_pedestrians_crossing_ahead(tmp_path):
    """The obstacle probe's data: with no background agents, only the protocol's crossers can
    be ahead, and only the evaluation world spawns them."""
    crossers_only = {
        "vehicles": 0,
        "pedestrians": 0,
        "eval_pedestrian_interval_s": [1.0, 2.0],
        "eval_pedestrian_ahead_m": [22.0, 32.0],
    }
    spec = {
        **SPEC.as_dict(),
        "towns": SPEC.towns,
        "traffic": crossers_only,
        "shards": 1,
        "episodes_per_shard": 1,
        "episode_steps": 100,
    }
    del spec["world_mode"]
    obstacle = {}
    for mode in ("train", "eval"):
        collect(tmp_path / mode, CollectSpec(**spec, world_mode=mode))
        obstacle[mode] = load(tmp_path / mode, "all")["obstacle_distance"]
    assert (obstacle["train"] >= FAR).all()
    assert (obstacle["eval"] < 15.0).any()
    with pytest.raises(ConfigError, match="dataset.world_mode: must be 'train' or 'eval'"):
        CollectSpec(**spec, world_mode="evaluation").validate()
