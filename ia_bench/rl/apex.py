"""Ape-X (Horgan et al. 2018): actors fill a prioritised replay, one learner trains from it.

``train`` is the algorithm, top to bottom; *where* the actors run is a backend:

* ``InlineBackend``: every actor in this process, one round each in turn, the learner
  catching up after each round: deterministic for a seed (the CPU default and the tests);
* ``RayBackend``: one Ray actor per Ape-X actor, on this machine or a cluster
  (``ray.init(address=...)``); the learner trains while the actors play.

A round is ``sync_every`` actor steps with fixed weights; new weights go out with the next
round. Synchronised (the paper's single-town setting): the learner takes one update per
``update_every`` actor steps, and an actor's next round waits while the learner lags,
``learner progress + lag <= actor steps`` (progress counted in actor steps). Free-running
(``apex.synchronised=false``, the multi-town setting; Ray only, inline is sequential): the
learner updates as fast as it can while the actors play, and no actor ever waits.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from tqdm import tqdm

from ia_bench.affordance.features import FrozenEncoder
from ia_bench.affordance.train import PRECISIONS
from ia_bench.env import UrbanDrivingEnv
from ia_bench.rl.actor import Actor, Report
from ia_bench.rl.inputs import make_observer
from ia_bench.rl.learner import Learner, make_network
from ia_bench.rl.replay import PrioritizedReplay
from ia_bench.rl.snapshots import Checkpoint, save_config, save_snapshot
from ia_bench.rl.spec import ActorConfig, AgentSpec, ApexSpec
from ia_bench.sim.spec import ConfigError, WorldSpec
from ia_bench.vocab import ENCODER_TORSOS


def build_actor(config: ActorConfig, index: int, round_seed: int = 0, stream_starts: list[int] | None = None) -> Actor:
    """Actor ``index``; ``round_seed`` varies its env seeds across resumes of a run, whose
    streams continue at ``stream_starts`` (the replay's entries written so far)."""
    first = index * config.apex.envs_per_actor
    envs = [UrbanDrivingEnv(**config.env_of(first + e)) for e in range(config.apex.envs_per_actor)]
    seed = int(np.random.SeedSequence([config.seed, index, round_seed]).generate_state(1)[0])
    return Actor(index, envs, observer(config), make_network(config), config.actions, config.agent, config.apex.local_buffer, seed,
                 stream_starts)


def observer(config: ActorConfig):
    """What the actors store of a batch of observations: the frozen encoder's features or its
    heads' affordances (run where the actor runs), the ground-truth affordances, or the pixels
    for a torso trained by RL."""
    encoder = FrozenEncoder(config.encoder, PRECISIONS[config.agent.encoder_precision]) if config.torso in ENCODER_TORSOS else None
    return make_observer(config.torso, encoder, WorldSpec.from_dict(config.env.get("world") or {}))  # as the env builds it


def _starts(written: list[int], apex: ApexSpec, index: int) -> list[int]:
    return written[index * apex.envs_per_actor:(index + 1) * apex.envs_per_actor]


class InlineBackend:
    def __init__(self, config: ActorConfig, round_seed: int, written: list[int]):
        self.apex = config.apex
        self.actors = [build_actor(config, i, round_seed, _starts(written, config.apex, i)) for i in range(config.apex.actors)]
        self._next = 0

    def rounds(self, weights: Callable[[], dict], may_run: Callable[[], bool], block: bool = True) -> list[Report]:
        """The next actor's round (inline, the learner never lags: ``may_run`` always holds)."""
        actor = self.actors[self._next]
        self._next = (self._next + 1) % len(self.actors)
        actor.set_weights(weights())
        return [actor.run(self.apex.sync_every)]

    def close(self) -> None:
        pass


class RayBackend:
    def __init__(self, config: ActorConfig, round_seed: int, written: list[int]):
        try:
            import ray
        except ImportError:
            raise ConfigError("apex.backend: 'ray' needs Ray: pip install -e '.[ray]'") from None
        self.ray, self.apex = ray, config.apex
        if not ray.is_initialized():
            ray.init(address=config.apex.ray_address, include_dashboard=False, log_to_driver=False)
        available = int(ray.cluster_resources().get("CPU", 0))
        if config.apex.actors > available:
            raise ConfigError(f"apex.actors: {config.apex.actors} actors, but the Ray cluster has {available} CPUs (one per actor)")
        host = ray.remote(num_cpus=1)(_RayActorHost)
        self.actors = [host.remote(config, i, round_seed, _starts(written, config.apex, i)) for i in range(config.apex.actors)]
        self.running: dict = {}  # future -> actor index
        self.parked = list(range(len(self.actors)))

    def rounds(self, weights: Callable[[], dict], may_run: Callable[[], bool], block: bool = True) -> list[Report]:
        """Start the parked actors the learner allows, then the rounds that finished (waiting
        for one if ``block``)."""
        if self.parked and may_run():
            ref = self.ray.put(weights())
            for i in self.parked:
                self.running[self.actors[i].run.remote(ref, self.apex.sync_every)] = i
            self.parked = []
        if not self.running:
            return []
        done, _ = self.ray.wait(list(self.running), num_returns=1, timeout=None if block else 0)
        reports = []
        for future in done:
            reports.append(self.ray.get(future))
            self.parked.append(self.running.pop(future))
        return reports

    def close(self) -> None:
        for actor in self.actors:
            self.ray.kill(actor)


class _RayActorHost:
    """An Actor inside a Ray worker: one thread for torch, weights in, reports out."""

    def __init__(self, config: ActorConfig, index: int, round_seed: int, stream_starts: list[int]):
        torch.set_num_threads(1)
        self.actor = build_actor(config, index, round_seed, stream_starts)

    def run(self, weights: dict, steps: int) -> Report:
        self.actor.set_weights(weights)
        return self.actor.run(steps)


BACKENDS = {"inline": InlineBackend, "ray": RayBackend}


@dataclass
class Progress:
    """The run's counters: saved in checkpoints."""

    actor_steps: int = 0
    learning_began: int | None = None  # actor steps when the replay (last) reached learn_start transitions
    updates_before: int = 0  # learner updates by then (nonzero after a resume without the replay)
    snapshots: list[int] = field(default_factory=list)
    resumes: int = 0

    def learner_progress(self, updates: int, update_every: int) -> int:
        """The learner's progress in actor steps (all of them before learning begins: no waiting)."""
        if self.learning_began is None:
            return self.actor_steps
        return self.learning_began + (updates - self.updates_before) * update_every


def train(config: ActorConfig, folder: str | Path, log: Callable[[dict[str, float], int], None] = lambda metrics, step: None,
          progress_bar: bool = True) -> Progress:
    """Train (or resume) the agent in ``folder``: checkpoint, snapshots; ``log(metrics, actor_steps)`` per round."""
    agent, apex = config.agent, config.apex
    folder = Path(folder)
    checkpoint = Checkpoint(folder, config)
    save_config(folder, config)
    replay = PrioritizedReplay(agent.memory, apex.streams, config.state_shape, config.state_dtype, n_step=agent.n_step,
                               gamma=agent.gamma, priority_exponent=agent.priority_exponent, seed=config.seed)
    torch.manual_seed(config.seed)
    learner = Learner(make_network(config), replay, agent, config.seed)
    progress = checkpoint.restore(learner, replay) or Progress()
    if progress.actor_steps >= agent.steps:  # finished: no actors to start
        return progress
    backend = BACKENDS[apex.backend](config, progress.resumes, replay.written.tolist())
    bar = tqdm(total=agent.steps, initial=progress.actor_steps, desc="train", unit="step", disable=not progress_bar)

    free_running = apex.backend == "ray" and not apex.synchronised
    learned: list[dict[str, float]] = []  # the learner's updates since the last logged round

    def may_run() -> bool:  # synchronised mode: no new actor round while the learner lags
        return free_running or progress.learner_progress(learner.updates, agent.update_every) + apex.lag > progress.actor_steps

    try:
        while progress.actor_steps < agent.steps:
            learning = progress.learning_began is not None
            for report in backend.rounds(learner.weights, may_run, block=not (free_running and learning)):
                for chunk in report.chunks:
                    replay.add(chunk.stream, chunk.first_step, chunk.entries)
                    replay.set_priorities(chunk.stream, chunk.steps, chunk.losses)
                progress.actor_steps += report.steps
                if progress.learning_began is None and len(replay) >= agent.learn_start:
                    progress.learning_began, progress.updates_before = progress.actor_steps, learner.updates
                if not free_running:
                    learned += _catch_up(learner, progress, agent)
                log(_round_metrics(report, learned, replay), progress.actor_steps)
                learned = []
                bar.update(report.steps)
                if progress.actor_steps // agent.snapshot_every > len(progress.snapshots):
                    progress.snapshots.append(progress.actor_steps)
                    save_snapshot(folder, progress.actor_steps, learner.online, config)
                if progress.actor_steps >= agent.steps or checkpoint.due(progress.actor_steps):
                    checkpoint.save(learner, replay, progress)
            if free_running and learning:  # the learner as fast as it can while the actors play
                learned.append(learner.update(_beta(agent, progress.actor_steps)))
    finally:
        bar.close()
        backend.close()
    return progress


def _beta(agent: AgentSpec, actor_steps: int) -> float:
    """The importance-sampling exponent, annealed linearly from beta_start to 1 over the run."""
    return agent.beta_start + (1.0 - agent.beta_start) * min(1.0, actor_steps / agent.steps)


def _catch_up(learner: Learner, progress: Progress, agent: AgentSpec) -> list[dict[str, float]]:
    """The learner's updates due at the current actor steps (one per ``update_every``)."""
    if progress.learning_began is None:
        return []
    due = progress.updates_before + (progress.actor_steps - progress.learning_began) // agent.update_every
    return [learner.update(_beta(agent, progress.actor_steps)) for _ in range(max(0, due - learner.updates))]


def _round_metrics(report: Report, learned: list[dict], replay: PrioritizedReplay) -> dict[str, float]:
    metrics = {"replay_size": float(len(replay)), "mean_q": report.mean_q, "actor_steps_per_s": report.steps / max(report.seconds, 1e-9),
               "replay_bytes_per_transition": float(replay.nbytes_per_transition)}
    if learned:
        metrics.update({k: float(np.mean([m[k] for m in learned])) for k in learned[0] if k != "seconds"})
        metrics["learner_updates_per_s"] = len(learned) / max(sum(m["seconds"] for m in learned), 1e-9)
    if report.episodes:
        for key in report.episodes[0]:
            if key != "reason":
                metrics[f"episode_{key}"] = float(np.mean([e.get(key, 0.0) for e in report.episodes]))
        for reason in {e["reason"] for e in report.episodes}:
            metrics[f"termination_{reason}"] = float(sum(e["reason"] == reason for e in report.episodes))
    return metrics
