"""Ape-X (Horgan et al. 2018): actors fill a prioritised replay, one learner trains from it.

``train`` is the algorithm, top to bottom; *where* the actors run is a backend
(``ia_bench.rl.backends``: inline, in processes beside the learner, or on Ray).

A round is ``sync_every`` actor steps with fixed weights; new weights go out with the next
round. Synchronised (the paper's single-town setting): the learner takes one update per
``update_every`` actor steps, and an actor's next round waits while the learner lags,
``learner progress + lag <= actor steps`` (progress counted in actor steps). Free-running
(``apex.synchronised=false``, the multi-town setting; Ray only, inline is sequential): the
learner updates as fast as it can while the actors play, and no actor ever waits.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ia_bench.clock import RunClock
from ia_bench.rl.actor import Report
from ia_bench.rl.backends import BACKENDS
from ia_bench.rl.learner import Learner, make_network
from ia_bench.rl.replay import PrioritizedReplay
from ia_bench.rl.snapshots import Checkpoint, save_config, save_snapshot
from ia_bench.rl.spec import ActorConfig, AgentSpec


@dataclass
class Progress:
    """The run's counters: saved in checkpoints."""

    actor_steps: int = 0
    learning_began: int | None = None  # actor steps when the replay (last) reached learn_start transitions
    updates_before: int = 0  # learner updates by then (nonzero after a resume without the replay)
    snapshots: list[int] = field(default_factory=list)
    resumes: int = 0
    # seconds the train loop has run, summed over its segments from their checkpoints (a pause
    # between them or a SIGSTOP within one, and the rounds a kill lost, not counted); None for a
    # run begun before it was recorded
    wall_s: float | None = 0.0

    def learner_progress(self, updates: int, update_every: int) -> int:
        """The learner's progress in actor steps (all of them before learning begins: no waiting)."""
        if self.learning_began is None:
            return self.actor_steps
        return self.learning_began + (updates - self.updates_before) * update_every


def train(
    config: ActorConfig,
    folder: str | Path,
    log: Callable[[dict[str, float], int], None] = lambda metrics, step: None,
    progress_bar: bool = True,
    stop: Callable[[], bool] = lambda: False,
) -> Progress:
    """Train (or resume) the agent in ``folder``: checkpoint, snapshots; ``log(metrics, actor_steps)``
    per round. Once ``stop()`` holds (a SIGTERM), the loop checkpoints at the end of its round and
    returns: the next call resumes there."""
    clock = RunClock()  # this segment's wall time counts from here: the resume's load included
    agent, apex = config.agent, config.apex
    folder = Path(folder)
    checkpoint = Checkpoint(folder, config)
    save_config(folder, config)
    replay = PrioritizedReplay(
        agent.memory,
        apex.streams,
        config.state_shape,
        config.state_dtype,
        n_step=agent.n_step,
        gamma=agent.gamma,
        priority_exponent=agent.priority_exponent,
        seed=config.seed,
    )
    torch.manual_seed(config.seed)
    learner = Learner(make_network(config), replay, agent, config.seed)
    progress = checkpoint.restore(learner, replay) or Progress()
    wall_before = progress.wall_s
    if progress.actor_steps >= agent.steps:  # finished: no actors to start
        return progress
    backend = BACKENDS[apex.backend](config, progress.resumes, replay.written.tolist())
    bar = tqdm(total=agent.steps, initial=progress.actor_steps, desc="train", unit="step", disable=not progress_bar)
    rate = _WallRate(clock, progress.actor_steps, learner.updates)

    free_running = apex.backend == "ray" and not apex.synchronised
    learned: list[dict[str, float]] = []  # the learner's updates since the last logged round

    def may_run() -> bool:  # synchronised mode: no new actor round while the learner lags
        return (
            free_running
            or progress.learner_progress(learner.updates, agent.update_every) + apex.lag > progress.actor_steps
        )

    with clock.counting(), contextlib.closing(backend), bar:  # on the way out: the bar, the actors, the handler
        while progress.actor_steps < agent.steps:
            learning = progress.learning_began is not None
            for report in backend.rounds(learner.weights, may_run, block=not (free_running and learning)):
                for chunk in report.chunks:
                    replay.add(chunk.stream, chunk.first_step, chunk.entries)
                    replay.set_priorities(chunk.stream, chunk.steps, chunk.losses)
                progress.actor_steps += report.steps
                if wall_before is not None:
                    progress.wall_s = wall_before + clock.seconds()
                if progress.learning_began is None and len(replay) >= agent.learn_start:
                    progress.learning_began, progress.updates_before = progress.actor_steps, learner.updates
                if not free_running:
                    learned += _catch_up(learner, progress, agent)
                log(
                    {**_round_metrics(report, learned, replay), **rate.metrics(progress.actor_steps, learner.updates)},
                    progress.actor_steps,
                )
                learned = []
                bar.update(report.steps)
                bar.set_postfix_str(f"{rate.updates_per_s:.1f} updates/s", refresh=False)
                if progress.actor_steps // agent.snapshot_every > len(progress.snapshots):
                    progress.snapshots.append(progress.actor_steps)
                    save_snapshot(folder, progress.actor_steps, learner.online, config, progress.wall_s)
                stopping = stop()
                if progress.actor_steps >= agent.steps or checkpoint.due(progress.actor_steps) or stopping:
                    checkpoint.save(learner, replay, progress)
                if stopping:
                    return progress
            if free_running and learning:  # the learner as fast as it can while the actors play
                learned.append(learner.update(_beta(agent, progress.actor_steps)))
    return progress


class _WallRate:
    """The loop's env steps/s and learner updates/s by its clock (actors and learner
    together), over the run so far and since the last report."""

    def __init__(self, clock: RunClock, steps: int, updates: int):
        self.clock = clock
        self.start = self.last = (clock.seconds(), steps, updates)
        self.updates_per_s = 0.0

    def metrics(self, steps: int, updates: int) -> dict[str, float]:
        now = self.clock.seconds()
        t0, _, u0 = self.start
        t1, s1, u1 = self.last
        self.last = (now, steps, updates)
        self.updates_per_s = (updates - u0) / max(now - t0, 1e-9)
        return {
            "loop_steps_per_s": (steps - s1) / max(now - t1, 1e-9),
            "loop_updates_per_s": (updates - u1) / max(now - t1, 1e-9),
            "learner_updates": float(updates),
        }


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
    metrics = {
        "replay_size": float(len(replay)),
        "mean_q": report.mean_q,
        "actor_steps_per_s": report.steps / max(report.seconds, 1e-9),
        "replay_bytes_per_transition": float(replay.nbytes_per_transition),
    }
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
