"""What an RL run leaves on disk: snapshots of the online network (for bagging and curves)
and a checkpoint to resume from.

    config.json                the run's ActorConfig (world, encoder, actions, agent, actors, seed)
    snapshot-000001000000.pt   online weights at actor step 1M, the network's signature, the seconds of RL by then
    checkpoint.pt              learner (networks, optimiser, generator), counters, [replay]

Both are sealed (``ia_bench.sealed``): written to a temporary name and renamed, so that a
killed run keeps the previous file whole, with a digest checked on every read, so that a
corrupt file is an error naming it and never a result. A snapshot records the action set and
the network sizes it was trained with, and loading it into another architecture fails naming
both.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from ia_bench import sealed
from ia_bench.affordance.encoder import STATE_GRID
from ia_bench.config import ConfigError
from ia_bench.env import EnvSpec
from ia_bench.rl.actions import ActionSet
from ia_bench.rl.networks import ConditionalIQN
from ia_bench.rl.spec import ActorConfig, AgentSpec, ApexSpec
from ia_bench.sim.spec import TownSpec

CHECKPOINT = "checkpoint.pt"
CONFIG = "config.json"
NETWORK_FIELDS = ("hidden", "branch_hidden", "embedding")


def signature(config) -> dict:
    """The architecture of a run's network: action set, torso, state size and layer sizes."""
    agent = asdict(config.agent)
    projection = {"state_projection": agent["state_projection"]} if agent["state_projection"] else {}
    return {
        "actions": asdict(config.actions),
        "torso": config.torso,
        "state_size": config.state_size,
        **{k: agent[k] for k in NETWORK_FIELDS},
        **projection,  # keyed where set: the signatures of earlier snapshots unchanged
    }


def save_config(folder: Path, config: ActorConfig) -> None:
    """The run's config, its encoder named relative to the cache root where it lies in the same
    cache as the agent (``encoder/<key>/checkpoint.pt``): a cache copied or mounted elsewhere reads
    its own encoder."""
    saved = asdict(config)
    if config.encoder is not None and Path(config.encoder).resolve().is_relative_to(_cache_root(folder)):
        saved["encoder"] = str(Path(config.encoder).resolve().relative_to(_cache_root(folder)))
    text = json.dumps(saved, indent=1, sort_keys=True)
    sealed.write(Path(folder) / CONFIG, lambda tmp: tmp.write_text(text))


def load_config(folder: Path) -> ActorConfig:
    """The ActorConfig an agent folder was trained with."""
    path = Path(folder) / CONFIG
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not an agent folder (no {CONFIG})")
    d = json.loads(sealed.verify(path).read_text())
    encoder = (
        d["encoder"]
        if d["encoder"] is None or Path(d["encoder"]).is_absolute()
        else str(_cache_root(folder) / d["encoder"])
    )
    return ActorConfig(
        env=EnvSpec.from_dict(d["env"]),
        encoder=encoder,
        actions=ActionSet.from_dict(d["actions"]),
        agent=AgentSpec.from_dict(d["agent"]),
        apex=ApexSpec.from_dict(d["apex"]),
        seed=d["seed"],
        torso=d.get("torso", "frozen"),
        towns=tuple(TownSpec.from_dict(town) for town in d.get("towns", ())),
        state_grid=d.get("state_grid", STATE_GRID),
    )  # folders from before these fields: their defaults


def _cache_root(folder: Path) -> Path:
    """The cache an agent folder (``<root>/agent/<key>``) lies in."""
    return Path(folder).resolve().parent.parent


def snapshot_path(folder: Path, step: int) -> Path:
    return Path(folder) / f"snapshot-{step:012d}.pt"


def snapshot_steps(folder: Path) -> list[int]:
    """The actor steps of an agent folder's snapshots, in order."""
    return sorted(int(p.stem.split("-")[1]) for p in Path(folder).glob("snapshot-*.pt"))


def save_snapshot(folder: Path, step: int, network: ConditionalIQN, config, wall_s: float | None = None) -> Path:
    """The online weights at actor ``step``, with the seconds the train loop had run by then
    (``wall_s``, None where unknown): Figure 7's axis of wall time."""
    path = snapshot_path(folder, step)
    state = {"step": step, "signature": signature(config), "network": network.state_dict(), "wall_s": wall_s}
    sealed.save_torch(state, path)
    return path


def load_snapshot(path: Path, config=None) -> tuple[dict, dict]:
    """(weights, signature) of a snapshot; with ``config``, refuse another architecture."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such snapshot")
    state = sealed.load_torch(path)
    if config is not None and state["signature"] != signature(config):
        raise ConfigError(
            f"{path}: a snapshot of another network ({state['signature']}); this run's is {signature(config)}"
        )
    return state["network"], state["signature"]


def snapshot_wall_s(path: Path) -> float | None:
    """The seconds the train loop had run when it took the snapshot at ``path``; None for a
    run begun before they were recorded."""
    return sealed.load_torch(Path(path), mmap=True).get("wall_s")  # mmap: the weights stay on disk


def trained_steps(folder: Path) -> int:
    """The actor steps an agent folder's checkpoint has done (0 without one)."""
    path = Path(folder) / CHECKPOINT
    if not path.is_file():
        return 0
    return sealed.load_torch(path, mmap=True)["progress"].actor_steps  # mmap: the weights stay on disk


class Checkpoint:
    def __init__(self, folder: Path, config):
        self.folder, self.config = Path(folder), config
        self.folder.mkdir(parents=True, exist_ok=True)
        self.path = self.folder / CHECKPOINT
        self._last = 0

    def due(self, actor_steps: int) -> bool:
        return actor_steps - self._last >= self.config.agent.checkpoint_every

    def save(self, learner, replay, progress) -> None:
        state = {"signature": signature(self.config), "learner": learner.state_dict(), "progress": progress}
        if self.config.agent.checkpoint_replay:
            state["replay"] = _as_tensors(replay.state_dict())
        sealed.save_torch(state, self.path)
        self._last = progress.actor_steps

    def restore(self, learner, replay):
        """The saved progress (learner and, if saved, replay restored in place), or None."""
        if not self.path.is_file():
            return None
        state = sealed.load_torch(self.path)
        if state["signature"] != signature(self.config):
            raise ConfigError(
                f"{self.path}: a checkpoint of another network ({state['signature']}); "
                f"this run's is {signature(self.config)}"
            )
        learner.load_state_dict(state["learner"])
        progress = state["progress"]
        if "wall_s" not in vars(progress):  # a run begun before its wall time was recorded: unknown
            progress.wall_s = None
        progress.resumes += 1
        if "replay" in state:
            replay.load_state_dict(_as_arrays(state["replay"]))
        else:  # the replay starts empty: learning waits until it holds learn_start transitions again
            progress.learning_began = None
        self._last = progress.actor_steps
        return progress


def _as_tensors(state: dict) -> dict:
    """The replay's arrays as tensors on the same memory: torch.save writes a tensor ~3.5x faster
    than it pickles an array, and loads it ~10x faster (the mini replay's 100k transitions, 390
    MB: 1.2 s against 4.2 written, 0.3 against 2.9 read)."""
    return {k: torch.from_numpy(v) if isinstance(v, np.ndarray) else v for k, v in state.items()}


def _as_arrays(state: dict) -> dict:
    """A checkpoint's replay as arrays: those saved as tensors, or as arrays by runs before."""
    return {k: v.numpy() if isinstance(v, torch.Tensor) else v for k, v in state.items()}
