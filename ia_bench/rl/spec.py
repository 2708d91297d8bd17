"""The RL phase's config: the agent (``rl``), how its actors run (``apex``), and together with
the world and the action set, everything an actor needs (``ActorConfig``).

Defaults are the paper's and its authors' Rainbow-IQN Ape-X code (their released defaults); the
scales (``conf/scale/``) shrink the sizes, never the algorithm.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace

import numpy as np
import torch

from ia_bench.affordance.encoder import STATE_GRID
from ia_bench.affordance.runtime import (
    INSTALL,
    INT8,
    RUNTIMES,
    check_device,
    check_runtime,
    quantization_installed,
    resolve_device,
    resolve_encoder_precision,
)
from ia_bench.config import ConfigError, check_field, identity_fields, spec_from_dict
from ia_bench.env import EnvSpec
from ia_bench.precision import AUTO, PRECISIONS
from ia_bench.rl import inputs
from ia_bench.rl.actions import ActionSet
from ia_bench.sim.spec import TownSpec
from ia_bench.vocab import ENCODER_TORSOS, RL_TORSOS

OPTIMISERS = ("radam", "adam")
ENV_BYTES = 32 * 2**20  # an env's town, traffic, camera and frames, with room (measured: ~5 MB in town05 at 64 px)
ACTOR_PROCESS_BYTES = 2**30  # an actor's own process: Python, torch, OpenVINO, its network, with room
REPLAY_ENTRY_EXTRA_BYTES = 64  # a replay entry beside its state: history, command, action, reward, priority
BACKENDS = ("inline", "process", "ray")


def _physical_memory() -> int | None:
    """This machine's RAM in bytes (None where the OS does not say)."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


@dataclass(frozen=True)
class AgentSpec:
    # network
    hidden: int = 1024  # Noisy 8192 -> hidden after the quantile embedding
    branch_hidden: int = 512  # each command branch's hidden layer
    embedding: int = 64  # cos(pi i tau), i = 1..64
    noisy_std: float = 0.1
    # the frozen features through ReLU(Linear) trained by RL to this width before the quantile
    # product (ia_bench.rl.inputs.ProjectedFeatureTorso); 0: the features themselves, the paper's.
    # The frozen torso's alone: the others have no features to project (ActorConfig).
    state_projection: int = 0
    # IQN
    n_taus: int = 64  # N, quantiles of Z(s, a) in the loss
    n_target_taus: int = 64  # N', quantiles of the target
    k_taus: int = 32  # K, quantiles averaged to act (and to pick a* in the double-Q target)
    kappa: float = 1.0
    n_step: int = 3
    gamma: float = 0.99
    # optimisation
    optimizer: str = "radam"  # radam (the paper) | adam
    lr: float = 5e-5
    adam_eps: float = 3e-4
    batch_size: int = 32
    grad_clip: float = 10.0  # max gradient norm (the authors' Rainbow code)
    # replay and schedule, in actor steps (all actors together)
    memory: int = 90_000  # the replay's transitions, training in one town
    memory_multi_town: int = 450_000  # ...in several (train_towns: the paper's Table 3), in place of memory
    priority_exponent: float = 0.2  # priority = loss ** 0.2
    beta_start: float = 0.4  # importance-sampling exponent, annealed linearly to 1 over the run
    learn_start: int = 80_000  # transitions in the replay before the first update
    update_every: int = 4  # one learner update per this many actor steps
    target_update: int = 32_000
    steps: int = 20_000_000
    snapshot_every: int = 1_000_000  # kept for bagging and curves
    checkpoint_every: int = 100_000  # resume point (network, optimiser, counters)
    checkpoint_replay: bool = False  # also save the replay (its size: memory x ~16 kB)
    # the frozen encoder on the actors' CPU: fp32 | bf16 | int8 (OpenVINO) | auto (bf16 where the
    # hardware computes in it, else int8 where OpenVINO can, else fp32; held resolved); torsos
    # without a frozen encoder keep fp32 (ActorConfig)
    encoder_precision: str = "fp32"
    # where it runs (not in an agent's key): resolved by each process that builds a network or an encoder
    # the learner, the actors' networks and the frozen encoder: cpu | cuda | auto (the GPU where
    # there is one)
    device: str = "auto"
    # the frozen encoder's inference: torch | openvino | auto (OpenVINO on a CPU where installed)
    encoder_runtime: str = "auto"

    def __post_init__(self):
        usable = self.device == AUTO or self.device == "cpu" or (self.device == "cuda" and torch.cuda.is_available())
        # a bad device or runtime resolves as the CPU or torch here: validate names it
        device = resolve_device(self.device) if usable else "cpu"
        runtime = self.encoder_runtime if self.encoder_runtime in (*RUNTIMES, AUTO) else "torch"
        precision = resolve_encoder_precision(self.encoder_precision, device, runtime)
        object.__setattr__(self, "encoder_precision", precision)

    @classmethod
    def from_dict(cls, data: dict, where: str = "rl") -> AgentSpec:
        return spec_from_dict(cls, dict(data), where)

    def validate(self, where: str = "rl") -> None:
        for name in (
            "hidden",
            "branch_hidden",
            "embedding",
            "n_taus",
            "n_target_taus",
            "k_taus",
            "n_step",
            "batch_size",
            "memory",
            "update_every",
            "target_update",
            "steps",
            "snapshot_every",
            "checkpoint_every",
        ):
            check_field(getattr(self, name) > 0, where, name, "must be > 0")
        check_field(self.state_projection >= 0, where, "state_projection", "must be >= 0 (0: none)")
        check_field(0 < self.gamma <= 1, where, "gamma", "must be in (0, 1]")
        check_field(self.optimizer in OPTIMISERS, where, "optimizer", f"must be one of {list(OPTIMISERS)}")
        check_field(self.lr > 0 and self.adam_eps > 0, where, "lr", "lr and adam_eps must be > 0")
        check_field(0 <= self.beta_start <= 1, where, "beta_start", "must be in [0, 1]")
        check_field(
            self.batch_size <= self.learn_start <= self.memory, where, "learn_start", "must be in [batch_size, memory]"
        )
        check_field(
            self.target_update % self.update_every == 0, where, "target_update", "must be a multiple of update_every"
        )
        check_field(
            self.encoder_precision in (*PRECISIONS, INT8),
            where,
            "encoder_precision",
            f"must be one of {sorted(PRECISIONS)}, {INT8!r} or {AUTO!r}",
        )
        if self.encoder_precision == INT8:
            check_field(
                self.encoder_runtime != "torch" and resolve_device(self.device) == "cpu" and quantization_installed(),
                where,
                "encoder_precision",
                f"'int8' runs on OpenVINO on the CPU, quantized by NNCF ({INSTALL}); this run has "
                f"encoder_runtime={self.encoder_runtime!r}, device={self.device!r}",
            )
        for name, check in (
            ("device", lambda: check_device(self.device)),
            ("encoder_runtime", lambda: check_runtime(self.encoder_runtime, resolve_device(self.device))),
        ):
            try:
                check()
            except ValueError as error:
                raise ConfigError(f"{where}.{name}: {error}") from None

    @property
    def torch_device(self) -> str:
        """``device`` resolved on this machine."""
        return resolve_device(self.device)

    def key(self) -> dict:
        """The fields that determine the agent this spec trains: not where it runs (the device,
        the encoder's runtime) nor ``memory_multi_town`` (a multi-town run's ``memory`` holds
        it); the fields added after agents were first keyed only where set."""
        return {
            k: v
            for k, v in identity_fields(self, ("state_projection",)).items()
            if k not in ("device", "encoder_runtime", "memory_multi_town")
        }


@dataclass(frozen=True)
class ApexSpec:
    backend: str = "inline"  # inline: one process | process: an actor per process, beside the learner | ray: Ray actors
    actors: int = 3  # 3 single town, 9 multi-town
    envs_per_actor: int = 1  # an actor steps its envs together and encodes their frames in one batch
    local_buffer: int = 1000  # transitions an actor keeps before pushing them with their priorities
    sync_every: int = 400  # actor steps between weight syncs (one round of an actor's work)
    synchronised: bool = True  # an actor waits while learn_start + T_learner + lag <= T_actors
    lag: int = 800  # the slack of the synchronised mode, in actor steps
    ray_address: str | None = None  # None: a local Ray; "auto" or "ray://host:10001": a cluster
    actor_threads: int = 1  # torch threads of each actor's process (backend process)

    @classmethod
    def from_dict(cls, data: dict, where: str = "apex") -> ApexSpec:
        return spec_from_dict(cls, dict(data), where)

    def validate(self, where: str = "apex") -> None:
        check_field(self.backend in BACKENDS, where, "backend", f"must be one of {list(BACKENDS)}")
        for name in ("actors", "envs_per_actor", "local_buffer", "sync_every", "lag", "actor_threads"):
            check_field(getattr(self, name) > 0, where, name, "must be > 0")
        check_field(
            self.synchronised or self.backend == "ray",
            where,
            "synchronised",
            f"false (free-running) needs backend ray; the {self.backend} backend is synchronised",
        )

    @property
    def streams(self) -> int:
        """Replay streams: one per env of every actor (each a time-ordered sequence)."""
        return self.actors * self.envs_per_actor


@dataclass(frozen=True)
class ActorConfig:
    """Everything an actor process needs to build itself (picklable, for Ray)."""

    env: EnvSpec  # the actors' envs: town, traffic, world in training mode, camera, the torso's observation
    encoder: str | None  # the frozen encoder's checkpoint (torsos "frozen", "predicted"); None for the others
    actions: ActionSet
    agent: AgentSpec
    apex: ApexSpec
    seed: int
    torso: str = "frozen"  # ia_bench.rl.inputs: the frozen encoder's features or heads, the ground truth, or pixels
    # multi-town training (the paper's Table 3): the towns dealt over the envs; () is env.town alone
    towns: tuple[TownSpec, ...] = ()
    state_grid: int = STATE_GRID  # the ResNet-18's state grid (the encoder variant's), frozen or trained by RL

    def __post_init__(self):
        # The frozen encoder's fields are a scale's presets for the torsos that read one: the
        # features' projection for "frozen", the encoder's precision for the encoder torsos. A
        # torso without them keeps their defaults, trained and keyed as if they were unset.
        agent = self.agent
        if self.torso != "frozen":
            agent = replace(agent, state_projection=0)
        if self.torso not in ENCODER_TORSOS:
            agent = replace(agent, encoder_precision=AgentSpec.encoder_precision)
        object.__setattr__(self, "agent", agent)

    def env_of(self, stream: int) -> EnvSpec:
        """The env of replay stream ``stream`` (one env of one actor): in multi-town training
        the towns are dealt round-robin, so each town gets the same share."""
        if not self.towns:
            return self.env
        return replace(self.env, town=self.towns[stream % len(self.towns)])

    @property
    def resolution(self) -> int:
        return self.env.camera.resolution

    @property
    def state_size(self) -> int:
        """S, what the torso gives the IQN head."""
        return inputs.state_size(self.torso, self.state_grid, self.agent.state_projection)

    @property
    def state_shape(self) -> tuple[int, ...]:
        """One replay entry's state."""
        return inputs.state_shape(self.torso, self.resolution, self.state_grid)

    @property
    def state_dtype(self):
        return inputs.state_dtype(self.torso)

    def validate(self, where: str = "encoder") -> None:
        check_field(self.torso in RL_TORSOS, where, "rl_torso", f"must be one of {list(RL_TORSOS)}")
        check_field(
            (self.encoder is not None) == (self.torso in ENCODER_TORSOS),
            where,
            "rl_torso",
            f"the {list(ENCODER_TORSOS)} torsos read a trained encoder; the others have none",
        )
        self.check_memory()

    def check_memory(self, physical: int | None = None) -> None:
        """Refuse, before any work, a run whose replay or envs this machine's memory (``physical``
        bytes; default: its RAM) cannot hold."""
        physical = physical or _physical_memory()
        if physical is None:
            return
        bytes_per_entry = (
            int(np.prod(self.state_shape)) * np.dtype(self.state_dtype).itemsize + REPLAY_ENTRY_EXTRA_BYTES
        )
        replay = self.agent.memory * bytes_per_entry
        gib = 2**30
        check_field(
            replay <= physical,
            "rl",
            "memory",
            f"a replay of {self.agent.memory:,} transitions of {bytes_per_entry:,} bytes needs "
            f"{replay / gib:.1f} GiB; this machine has {physical / gib:.1f} GiB",
        )
        processes = self.apex.actors if self.apex.backend != "inline" else 0
        actors = self.apex.streams * ENV_BYTES + processes * ACTOR_PROCESS_BYTES
        check_field(
            replay + actors <= physical,
            "apex",
            "envs_per_actor",
            f"{self.apex.actors} actor(s) x {self.apex.envs_per_actor} envs need ~{actors / gib:.1f} GiB "
            "beside the replay's "
            f"{replay / gib:.1f}; this machine has {physical / gib:.1f} GiB",
        )
