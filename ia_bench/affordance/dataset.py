"""The affordance dataset: the autopilot drives, the camera records, shards land on disk.

Each sample is what the encoder learns from: the frame stack (K, H, W, 3), the label masks of
the same K frames, and the affordances of the current frame (traffic light present, state,
distance and US/EU type, in-intersection, lateral distance and rotation - for the camera's
viewpoint, which is moved around the car per episode - the command and the speed).

Layout of a dataset folder::

    manifest.json        the config, and per finished shard: samples, episodes, sha256
    shard-00000.npz      whole episodes; written to a temporary name, then renamed

Shard ``k`` is fully determined by ``(seed, k)``, so an interrupted collection resumes at
the first shard that is missing or whose checksum does not match (a partial or corrupt
file is rewritten, never read as data), and gives the same dataset as an uninterrupted
run. Episodes never straddle shards, and the validation split is by episode.

A process hashes a shard file once while it stays the same file (inode, size, modification
and change times): the app's collect and pretrain stages read the mini preset's 14 GB three
times (the collection's check, the training split, the probes' stream), ~30 s of hashing each.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ia_bench.camera.renderer import Camera
from ia_bench.camera.spec import CameraSpec, camera_spec, viewpoint_affordances
from ia_bench.camera.stack import FrameStack
from ia_bench.config import ConfigError, check_field
from ia_bench.sealed import sha256
from ia_bench.sim.autopilot import Autopilot
from ia_bench.sim.spec import check_world_mode
from ia_bench.sim.world import World

MANIFEST = "manifest.json"
AFFORDANCES = (
    "light_present",
    "light_green",
    "light_distance",
    "light_type",
    "in_intersection",
    "lateral_distance",
    "rotation",
    "command",
    "speed",
    "obstacle_distance",
)


@dataclass(frozen=True)
class CollectSpec:
    towns: tuple = ("town05",)
    traffic: str = "default"
    camera: dict = field(default_factory=lambda: {"lateral_augment_m": 1.0, "yaw_augment_deg": 10.0, "weathers": "all"})
    shards: int = 4
    episodes_per_shard: int = 2
    episode_steps: int = 100  # frames recorded per episode (10 s at 10 FPS)
    warmup_steps: int = 20  # driven before recording, so that the stack holds real history
    validation_every: int = 10  # every 10th episode goes to the validation split
    seed: int = 0
    # "train": the training world; "eval": the evaluation protocol's, with its pedestrians
    # spawned crossing ahead (the probe data's obstacles away from lights, see probes.py)
    world_mode: str = "train"

    def validate(self, where: str = "dataset") -> None:
        check_field(len(self.towns) > 0, where, "towns", "needs at least one town")
        for name in ("shards", "episodes_per_shard", "episode_steps", "validation_every"):
            check_field(getattr(self, name) > 0, where, name, "must be > 0")
        check_field(self.warmup_steps >= 0, where, "warmup_steps", "must be >= 0")
        check_world_mode(self.world_mode, where, "world_mode")
        camera_spec(self.camera)

    def as_dict(self) -> dict:
        return json.loads(json.dumps(asdict(self)))


def _episode(world: World, camera: Camera, spec: CameraSpec, rng: np.random.Generator, steps: int, warmup: int) -> dict:
    """One recorded episode of the autopilot: arrays with a leading sample axis."""
    world.reset(rng)
    camera.begin_episode(rng)
    viewpoint = spec.draw_viewpoint(rng)
    pilot = Autopilot(world)
    frames, masks = FrameStack(spec.frame_offsets), FrameStack(spec.frame_offsets)
    rgb, labels = camera.render(*viewpoint)
    frames.reset(rgb)
    masks.reset(labels)
    out: dict[str, list] = {"images": [], "labels": [], **{k: [] for k in AFFORDANCES}}
    for t in range(warmup + steps):
        result = world.step(*pilot())
        rgb, labels = camera.render(*viewpoint)
        frames.push(rgb)
        masks.push(labels)
        if result.terminated or result.truncated:
            break
        if t < warmup:
            continue
        out["images"].append(frames.stack())
        out["labels"].append(masks.stack())
        a = result.affordances
        values = {k: getattr(a, k) for k in AFFORDANCES}
        values["lateral_distance"], values["rotation"] = viewpoint_affordances(
            values["lateral_distance"], values["rotation"], viewpoint
        )
        for k, v in values.items():
            out[k].append(float(v) if k not in ("light_type", "command") else int(v))
    return {k: np.asarray(v) for k, v in out.items()}


def _write_shard(folder: str, index: int, spec_dict: dict) -> dict:
    """Collect and write shard ``index``; returns its manifest entry."""
    spec = CollectSpec(**{**spec_dict, "towns": tuple(spec_dict["towns"])})
    cam = camera_spec(spec.camera)
    rng = np.random.default_rng([spec.seed, index])
    parts = []
    for e in range(spec.episodes_per_shard):
        town = spec.towns[(index * spec.episodes_per_shard + e) % len(spec.towns)]
        world = World(town, spec.traffic, {"mode": spec.world_mode})
        episode = _episode(world, Camera(world, cam), cam, rng, spec.episode_steps, spec.warmup_steps)
        episode_id = index * spec.episodes_per_shard + e
        episode["episode"] = np.full(len(episode["speed"]), episode_id)
        episode["validation"] = np.full(len(episode["speed"]), episode_id % spec.validation_every == 0)
        parts.append(episode)
    arrays = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    path = Path(folder) / f"shard-{index:05d}.npz"
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)  # a killed writer leaves only a .tmp file, never a partial shard
    return {
        "file": path.name,
        "samples": len(arrays["speed"]),
        "episodes": spec.episodes_per_shard,
        "sha256": sha256(path),
    }


def collect(folder: str | Path, spec: CollectSpec, workers: int = 1) -> dict:
    """Collect the dataset into ``folder`` (resuming what is already there); returns the manifest."""
    spec.validate()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    manifest_path = folder / MANIFEST
    manifest = {"config": spec.as_dict(), "shards": {}}
    if manifest_path.exists():
        previous = json.loads(manifest_path.read_text())
        if previous.get("config") != manifest["config"]:
            raise ConfigError(
                f"{manifest_path}: holds a dataset of another config; use another folder (never overwritten)"
            )
        manifest = previous
    todo, _ = pending_shards(folder, spec)

    def record(k: int, entry: dict) -> None:
        manifest["shards"][str(k)] = entry
        tmp = manifest_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(manifest, indent=1, sort_keys=True))
        os.replace(tmp, manifest_path)

    bar = tqdm(total=spec.shards, initial=spec.shards - len(todo), desc="collect", unit="shard")
    if workers <= 1:
        for k in todo:
            record(k, _write_shard(str(folder), k, spec.as_dict()))
            bar.update()
    elif todo:
        # Leaving the block (done, or on a kill) terminates the workers with SIGTERM: they take
        # its default action, not the app's handler they were forked with (a traceback each).
        with multiprocessing.Pool(
            workers, initializer=signal.signal, initargs=(signal.SIGTERM, signal.SIG_DFL)
        ) as pool:
            for k, entry in zip(todo, pool.imap(_write_shard_job, [(str(folder), k, spec.as_dict()) for k in todo])):
                record(k, entry)
                bar.update()
    bar.close()
    return manifest


def _write_shard_job(job: tuple) -> dict:
    return _write_shard(*job)


def pending_shards(folder: str | Path, spec: CollectSpec) -> tuple[list[int], list[int]]:
    """(the shards ``collect`` would write, those of them that are listed but missing or fail
    their digest: damaged, to be rewritten)."""
    manifest_path = Path(folder) / MANIFEST
    listed = json.loads(manifest_path.read_text())["shards"] if manifest_path.is_file() else {}
    todo = [k for k in range(spec.shards) if not _shard_ok(Path(folder), listed.get(str(k)))]
    return todo, [k for k in todo if str(k) in listed]


def _shard_ok(folder: Path, entry: dict | None) -> bool:
    if entry is None:
        return False
    path = folder / entry["file"]
    return path.is_file() and sha256(path) == entry["sha256"]


def load(folder: str | Path, split: str = "train", without: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """All samples of a split ("train", "validation", or "all": a test set's every episode),
    checked against the manifest; ``without`` the arrays named (``("images",)`` for what a
    reader of the labels alone needs: the frame stacks are most of a split)."""
    return load_splits(folder, (split,), without)[split]


def load_splits(
    folder: str | Path, splits: tuple[str, ...], without: tuple[str, ...] = (), stream_images: bool = False
) -> dict[str, dict[str, np.ndarray]]:
    """{split: its arrays} as :func:`load` gives them, from one pass over the shards: each
    checksummed and decompressed once for all the splits (the mini preset's 14 GB, not twice);
    with ``stream_images``, each split's "images" are :class:`StreamedStacks`, read from disk
    only if and when asked for."""
    paths, keeps = _checked_shards(folder, splits)
    without = (*without, "images") if stream_images else without
    # Each array filled shard by shard into its final place: the split in memory once, not
    # twice as concatenating the shards' parts would (the frame stacks are ~147 kB a sample
    # at 96x96: the mini preset's 86k-frame training split holds 12.7 GB, not 25 at its peak).
    totals = {split: int(sum(keep[split].sum() for keep in keeps)) for split in splits}
    out: dict[str, dict[str, np.ndarray]] = {split: {} for split in splits}
    starts = dict.fromkeys(splits, 0)
    for path, keep in zip(paths, keeps):
        with np.load(path) as shard:
            for name in (f for f in shard.files if f not in without):
                values = shard[name]  # decompressed once, for every split
                for split in splits:
                    if name not in out[split]:
                        out[split][name] = np.empty((totals[split], *values.shape[1:]), values.dtype)
                    out[split][name][starts[split] : starts[split] + int(keep[split].sum())] = values[keep[split]]
            for split in splits:
                starts[split] += int(keep[split].sum())
    for split in splits if stream_images else ():
        out[split]["images"] = StreamedStacks.of(paths, keeps, split)
    return out


def streamed_stacks(folder: str | Path, split: str = "train") -> StreamedStacks:
    """A split's frame stacks (``load(folder, split)["images"]``), checked against the manifest,
    read from disk as they are asked for."""
    paths, keeps = _checked_shards(folder, (split,))
    return StreamedStacks.of(paths, keeps, split)


class StreamedStacks:
    """A split's frame stacks, decompressed one shard at a time as a reader walks them in
    order (as ``FrozenEncoder.features`` does, slice after slice): the probes command needs one
    shard's stacks in memory (~0.4 GB at the mini scale) for a split's 12.7 GB."""

    def __init__(self, parts: list[tuple[Path, np.ndarray]]):  # (a shard's file, the mask of its samples in the split)
        self.parts = parts
        self.starts = np.cumsum([0] + [int(keep.sum()) for _, keep in parts])  # (shards + 1,) each shard's first sample
        self.held: tuple[int, np.ndarray] | None = None  # (shard, its stacks in the split)

    @classmethod
    def of(cls, paths: list[Path], keeps: list[dict[str, np.ndarray]], split: str) -> StreamedStacks:
        """A split's, from :func:`_checked_shards`' shard files and masks."""
        return cls([(path, keep[split]) for path, keep in zip(paths, keeps)])

    def __len__(self) -> int:
        return int(self.starts[-1])

    def __getitem__(self, index: slice) -> np.ndarray:
        """The stacks of a contiguous slice, (B, K, H, W, 3) uint8."""
        start, stop, step = index.indices(len(self))
        if step != 1:
            raise IndexError("streamed stacks are read in contiguous slices")
        pieces = []
        while start < stop:
            shard = int(np.searchsorted(self.starts, start, side="right")) - 1
            end = min(stop, int(self.starts[shard + 1]))
            pieces.append(self._stacks(shard)[start - self.starts[shard] : end - self.starts[shard]])
            start = end
        return np.concatenate(pieces) if len(pieces) > 1 else pieces[0] if pieces else self._stacks(0)[:0]

    def _stacks(self, shard: int) -> np.ndarray:
        if self.held is None or self.held[0] != shard:
            path, keep = self.parts[shard]
            with np.load(path) as arrays:
                self.held = shard, arrays["images"][keep]
        return self.held[1]


def calibration_stacks(folder: str | Path, count: int, per_shard: int = 32) -> np.ndarray:
    """``count`` training frame stacks (count, K, H, W, 3), ``per_shard`` spread over each of the
    first shards, each shard verified: a fixed sample of the dataset (the int8 encoder's calibration)."""
    folder = Path(folder)
    manifest = json.loads((folder / MANIFEST).read_text())
    stacks = []
    for k in range(manifest["config"]["shards"]):
        entry = manifest["shards"][str(k)]
        if not _shard_ok(folder, entry):
            raise ConfigError(
                f"{folder / entry['file']}: missing or corrupt (checksum mismatch); collect again to rewrite it"
            )
        with np.load(folder / entry["file"]) as shard:
            train = shard["images"][~shard["validation"]]
        stacks.append(train[np.linspace(0, len(train) - 1, min(per_shard, len(train))).astype(int)])
        if sum(map(len, stacks)) >= count:
            break
    return np.concatenate(stacks)[:count]


def _checked_shards(folder: str | Path, splits: tuple[str, ...]) -> tuple[list[Path], list[dict[str, np.ndarray]]]:
    """The dataset's shard files, each checked against the manifest's checksum, and per shard
    {split: the mask of its samples in that split}."""
    for split in splits:
        if split not in ("train", "validation", "all"):
            raise ValueError(f"split must be 'train', 'validation' or 'all', got {split!r}")
    folder = Path(folder)
    manifest_path = folder / MANIFEST
    if not manifest_path.is_file():
        raise FileNotFoundError(f"{folder}: no {MANIFEST}; collect the dataset first")
    manifest = json.loads(manifest_path.read_text())
    expected = manifest["config"]["shards"]
    if len(manifest["shards"]) != expected:
        raise ConfigError(
            f"{manifest_path}: {len(manifest['shards'])} of {expected} shards collected; resume the collection"
        )
    paths, keeps = [], []
    for k in range(expected):
        entry = manifest["shards"][str(k)]
        if not _shard_ok(folder, entry):
            raise ConfigError(
                f"{folder / entry['file']}: missing or corrupt (checksum mismatch); collect again to rewrite it"
            )
        paths.append(folder / entry["file"])
        with np.load(paths[-1]) as shard:
            validation = shard["validation"]
            keeps.append(
                {
                    split: np.full(len(validation), True) if split == "all" else validation == (split == "validation")
                    for split in splits
                }
            )
    return paths, keeps
