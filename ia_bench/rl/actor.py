"""An Ape-X actor: its own copy of the network (noisy exploration, no epsilon), its envs, and
the frozen encoder run where the actor runs, batched over the actor's envs (its *observer*:
``ia_bench.rl.inputs``; for the pixel torsos, the preprocessed frames).

Every env is one replay *stream*: a time-ordered sequence of entries (the observation's
state, speed/steer history and command, the action, the reward), plus an entry for each
episode's final observation (action -1) so that the last transitions can bootstrap from it.
The actor keeps the entries in a local buffer and pushes them in ``Chunk``s with the initial
priorities of the transitions whose n-step look-ahead has arrived, computed with its own
network as online and target net (Horgan et al. 2018). The same class runs inline or inside
a Ray actor.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from ia_bench.rl.actions import ActionSet
from ia_bench.rl.learner import as_tensors
from ia_bench.rl.loss import iqn_loss, sample_taus
from ia_bench.rl.networks import ConditionalIQN
from ia_bench.rl.replay import n_step_targets, transitions
from ia_bench.rl.spec import AgentSpec

ENTRY_KEYS = ("state", "speed", "steer", "command", "action", "reward", "terminal")


@dataclass
class Chunk:
    """One stream's new entries (from ``first_step``) and priorities (losses) for its transitions at ``steps``."""

    stream: int
    first_step: int
    entries: dict[str, np.ndarray]
    steps: np.ndarray
    losses: np.ndarray


@dataclass
class Report:
    """What a round of an actor's work produced."""

    chunks: list[Chunk]
    episodes: list[dict]
    steps: int
    mean_q: float
    seconds: float


@dataclass
class _Stream:
    entries: dict[str, list] = field(default_factory=lambda: {k: [] for k in ENTRY_KEYS})
    first: int = 0  # the step of entries[...][0]
    pushed: int = 0  # entries before this step are in the replay
    prioritised: int = 0  # transitions before this step have their priority (or never get one)

    def append(self, **entry) -> None:
        for k in ENTRY_KEYS:
            self.entries[k].append(entry[k])

    def __len__(self) -> int:
        return len(self.entries["action"])


class Actor:
    def __init__(
        self,
        index: int,
        envs: list,
        observe: Callable[[list[dict]], np.ndarray],
        network: ConditionalIQN,
        actions: ActionSet,
        spec: AgentSpec,
        local_buffer: int,
        seed: int,
        stream_starts: list[int] | None = None,
    ):
        self.device = spec.torch_device
        self.envs, self.observe, self.network, self.actions, self.spec = (
            envs,
            observe,
            network.to(self.device).train(),
            actions,
            spec,
        )
        self.network.torso.eval()  # a BatchNorm torso normalises with the learner's statistics, not those of a few envs
        self.network.requires_grad_(False)
        self.local_buffer = local_buffer
        starts = stream_starts or [0] * len(envs)
        self.streams = [_Stream(first=k, pushed=k, prioritised=k) for k in starts]
        self.stream_ids = [index * len(envs) + e for e in range(len(envs))]
        self.generator = torch.Generator().manual_seed(seed)
        self.network.reset_noise(self.generator)
        self.obs = [env.reset(seed=seed * 1000 + e)[0] for e, env in enumerate(envs)]
        self.episode = [self._new_episode() for _ in envs]
        self.steps = 0
        self._q_sum, self._q_count = 0.0, 0

    @staticmethod
    def _new_episode() -> dict:
        return {"return": 0.0, "length": 0, "terms": {}}

    def set_weights(self, weights: dict[str, torch.Tensor]) -> None:
        self.network.load_state_dict(weights)

    def _states(self, observations: list[dict]) -> np.ndarray:
        return self.observe(observations)  # (E, *state_shape)

    @torch.no_grad()
    def act(self) -> list[dict]:
        """One step of every env; returns the episodes that ended (their records)."""
        obs = self.obs
        states = self._states(obs)  # (E, *state_shape)
        speed = np.stack([o["speed"] for o in obs])  # (E, 4)
        steer = np.stack([o["steer"] for o in obs])  # (E, 4)
        command = np.array([o["command"] for o in obs])  # (E,)
        taus = sample_taus(len(obs), self.spec.k_taus, self.generator, self.device)
        inputs = (torch.as_tensor(a, device=self.device) for a in (states, speed, steer, command))
        q = self.network.q_values(*inputs, taus).cpu()  # (E, A)
        best = q.max(dim=1)
        self._q_sum, self._q_count = self._q_sum + float(best.values.sum()), self._q_count + len(obs)
        actions = best.indices.numpy()
        controls = self.actions.control(actions, steer[:, -1])  # (E, 3)
        ended, finals = [], []
        for e, env in enumerate(self.envs):
            nxt, reward, terminated, truncated, info = env.step(controls[e])
            self.streams[e].append(
                state=states[e],
                speed=speed[e],
                steer=steer[e],
                command=command[e],
                action=actions[e],
                reward=reward,
                terminal=False,
            )
            record = self.episode[e]
            record["return"] += reward
            record["length"] += 1
            for name, value in info["reward_terms"].items():
                record["terms"][name] = record["terms"].get(name, 0.0) + value
            if terminated or truncated:
                finals.append((e, nxt, terminated))
                ended.append(
                    {
                        "return": record["return"],
                        "length": record["length"],
                        "distance_m": env.unwrapped.world.stats.distance,
                        "reason": info["reason"],
                        **{f"reward_{k}": v for k, v in record["terms"].items()},
                    }
                )
                self.episode[e] = self._new_episode()
                nxt = env.reset()[0]
            self.obs[e] = nxt
        if finals:  # the final observations, encoded together
            final_states = self._states([o for _, o, _ in finals])
            for (e, o, terminated), state in zip(finals, final_states):
                self.streams[e].append(
                    state=state,
                    speed=o["speed"],
                    steer=o["steer"],
                    command=o["command"],
                    action=-1,
                    reward=0.0,
                    terminal=terminated,
                )
        self.steps += len(self.envs)
        if self.steps // len(self.envs) % self.spec.update_every == 0:
            self.network.reset_noise(self.generator)
        return ended

    def run(self, steps: int) -> Report:
        """At least ``steps`` env steps (all envs together); pushes whenever the local buffer is full."""
        start, episodes, chunks, started = self.steps, [], [], time.perf_counter()
        self._q_sum, self._q_count = 0.0, 0
        while self.steps - start < steps:
            episodes += self.act()
            if sum(len(s) - (s.pushed - s.first) for s in self.streams) >= self.local_buffer:
                chunks += self.flush()
        return Report(
            chunks, episodes, self.steps - start, self._q_sum / max(1, self._q_count), time.perf_counter() - started
        )

    @torch.no_grad()
    def flush(self) -> list[Chunk]:
        """Every stream's unpushed entries, with the priorities of the transitions completed since."""
        spec, chunks, batches = self.spec, [], []
        for s in self.streams:
            arrays = {k: np.asarray(v) for k, v in s.entries.items()}
            returns, discounts, offsets, complete = n_step_targets(
                arrays["reward"], arrays["action"], arrays["terminal"], spec.n_step, spec.gamma
            )
            local = np.arange(s.prioritised - s.first, len(s))  # transitions not prioritised yet
            waiting = local[(arrays["action"][local] != -1) & ~complete[local]]
            cut = int(waiting[0]) if len(waiting) else len(s)  # the first still waiting for its look-ahead
            ready = local[(local < cut) & complete[local]]
            batches.append(transitions(arrays, ready, ready + offsets[ready], returns[ready], discounts[ready]))
            new = slice(s.pushed - s.first, len(s))
            chunks.append(
                Chunk(0, s.pushed, {k: v[new] for k, v in arrays.items()}, s.first + ready, np.zeros(len(ready)))
            )
            s.pushed, s.prioritised = s.first + len(s), s.first + cut
            keep = cut  # entries from the first waiting transition on are still needed
            s.entries = {k: v[keep:] for k, v in s.entries.items()}
            s.first += keep
        losses = self._losses(batches)
        for e, (chunk, loss) in enumerate(zip(chunks, losses)):
            chunk.stream, chunk.losses = self.stream_ids[e], loss
        return [c for c in chunks if len(c.entries["action"])]

    def _losses(self, batches: list[dict]) -> list[np.ndarray]:
        """The IQN loss of every ready transition, in minibatches of the learner's batch size."""
        spec, sizes = self.spec, [len(b["action"]) for b in batches]
        merged = {k: np.concatenate([b[k] for b in batches]) for k in batches[0]}
        out = []
        for start in range(0, sum(sizes), spec.batch_size):
            part = as_tensors({k: v[start : start + spec.batch_size] for k, v in merged.items()}, self.device)
            out.append(
                iqn_loss(
                    self.network,
                    self.network,
                    part,
                    spec.n_taus,
                    spec.n_target_taus,
                    spec.k_taus,
                    spec.kappa,
                    self.generator,
                )
                .cpu()
                .numpy()
            )
        losses = np.concatenate(out) if out else np.zeros(0)
        return np.split(losses, np.cumsum(sizes)[:-1])
