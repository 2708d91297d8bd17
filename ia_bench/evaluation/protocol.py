"""The test protocol (the paper, Section 5): every scenario of a suite, ``runs`` times each,
with the weather drawn from the test weathers and the traffic reset, all from the seed; in
evaluation mode only going off-road (or the time limit) ends an episode, infractions are
counted. Episodes run in worker processes (``backend="processes"``) or Ray actors
(``backend="ray"``, on this machine or a cluster), each of which builds its own envs and policy
once. A worker drives an agent's episodes ``episodes_per_worker`` at a time, in lockstep, its
frozen encoder and the bag's heads run once a step on all their observations
(``AgentPolicy.act_together``: each control the one that episode alone gets). Same seed, same
records, with any number of workers, of episodes per worker, and either backend (but the
records' wall times: an episode's runs from its reset to its end, its worker shared with the
episodes beside it).
"""

from __future__ import annotations

import multiprocessing
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from tqdm import tqdm

from ia_bench.camera.overlay import write_mp4
from ia_bench.config import ConfigError
from ia_bench.env import EnvSpec, UrbanDrivingEnv
from ia_bench.evaluation.episode import Episode, EpisodeRecord, Policy, drive
from ia_bench.evaluation.policies import PolicySpec
from ia_bench.evaluation.suites import Suite


@dataclass(frozen=True)
class Protocol:
    suite: Suite
    env: EnvSpec  # the town, traffic, world in eval mode, camera with the test weathers
    runs: int = 10
    scenarios: tuple[int, ...] | None = None  # indices into the suite; None: all
    seed: int = 0
    workers: int = 2
    video_s: float = 0.0  # film the first episode this long (an mp4 of the human view, written by its worker)
    backend: str = "processes"  # processes | ray
    ray_address: str | None = None
    episodes_per_worker: int = 1  # an agent's episodes a worker drives at once, in lockstep (the same records)

    def episodes(self) -> list[tuple[int, int, int]]:
        """(scenario index, run, env seed) of every episode."""
        indices = range(len(self.suite.scenarios)) if self.scenarios is None else self.scenarios
        bad = [i for i in indices if not 0 <= i < len(self.suite.scenarios)]
        if bad:
            raise ConfigError(
                f"evaluate.scenarios: {bad} not in suite {self.suite.name!r} of {len(self.suite.scenarios)}"
            )
        if self.runs < 1:
            raise ConfigError(f"evaluate.runs: must be >= 1, got {self.runs}")
        if self.backend not in ("processes", "ray"):
            raise ConfigError(f"evaluate: backend {self.backend!r}; processes or ray")
        if (
            isinstance(self.episodes_per_worker, bool)
            or not isinstance(self.episodes_per_worker, int)
            or self.episodes_per_worker < 1
        ):
            raise ConfigError(f"evaluate.episodes_per_worker: an integer >= 1, got {self.episodes_per_worker!r}")
        return [
            (i, run, int(np.random.SeedSequence([self.seed, i, run]).generate_state(1)[0]))
            for i in indices
            for run in range(self.runs)
        ]

    def start(
        self,
        env: UrbanDrivingEnv,
        index: int,
        run: int,
        seed: int,
        frames: list | None = None,
        watch: Callable[[dict, dict], None] | None = None,
    ) -> Episode:
        """Episode (``index``, ``run``) begun as this protocol drives it: the suite's time limit,
        what a time-up is called, whether a collision ends it. ``frames``: the human views of its
        first ``video_s``; ``watch``: see :class:`Episode`. Every caller (the evaluate stage,
        the trace, the perception check) begins here, so none drives a different episode."""
        max_steps, time_up = self.suite.time_limit(index, env.world.spec.dt)
        return Episode(
            env,
            self.suite.scenarios[index],
            seed,
            index,
            run,
            max_steps,
            frames,
            int(self.video_s / env.world.spec.dt),
            watch=watch,
            time_up=time_up,
            collision_ends=self.suite.collision_ends,
        )

    def drive(
        self,
        env: UrbanDrivingEnv,
        policy: Policy,
        index: int,
        run: int,
        seed: int,
        frames: list | None = None,
        watch: Callable[[dict, dict], None] | None = None,
    ) -> EpisodeRecord:
        """Episode (``index``, ``run``) driven to its end by ``policy`` (see ``start``)."""
        return drive(self.start(env, index, run, seed, frames, watch), policy)


_worker: dict = {}


def _start_worker(policy: PolicySpec, env: EnvSpec, filming: bool, envs: int) -> None:
    torch.set_num_threads(1)  # one core per worker process
    mode = "rgb_array" if filming else None
    _worker.update(policy=policy.build(), envs=[env.make(render_mode=mode) for _ in range(envs)])


def _episodes(protocol: Protocol, group: list[tuple]) -> list[dict]:
    """The records of a group of episodes (index, run, seed, video or None) on the worker's
    envs: together where its policy can drive them so, else one after the other."""
    policy, envs = _worker["policy"], _worker["envs"]
    films = [[] if video else None for *_, video in group]
    if len(group) > 1:  # a greedy agent's (groups_of)
        episodes = [
            protocol.start(env, i, run, seed, frames) for env, (i, run, seed, _), frames in zip(envs, group, films)
        ]
        for episode in episodes:
            policy.reset(episode.env, episode.seed)
        live = [e for e in episodes if not e.over]
        while live:
            for episode, control in zip(live, policy.act_together([e.observation for e in live])):
                episode.step(control)
            live = [e for e in live if not e.over]
        records = [e.record() for e in episodes]
    else:
        records = [
            protocol.drive(envs[0], policy, i, run, seed, frames) for (i, run, seed, _), frames in zip(group, films)
        ]
    for (*_, video), frames in zip(group, films):
        if video and frames:
            write_mp4(frames, video)
    return [r.as_dict() for r in records]


def _episodes_job(job: tuple) -> list[dict]:
    return _episodes(*job)


def groups_of(policy: PolicySpec, protocol: Protocol, jobs: list[tuple]) -> list[list[tuple]]:
    """The jobs dealt to the workers: an agent's (greedy) ``episodes_per_worker`` at a time, in
    order, the others one at a time."""
    size = protocol.episodes_per_worker if policy.kind == "agent" and not policy.noisy else 1
    return [jobs[k : k + size] for k in range(0, len(jobs), size)]


def evaluate(
    policy: PolicySpec,
    protocol: Protocol,
    name: str = "evaluate",
    after_episode: Callable[[dict], None] = lambda record: None,
    done: list[dict] = (),
) -> tuple[pd.DataFrame, Path | None]:
    """The episode records (one row each, in episode order) and the first episode's video (or
    None). ``after_episode`` is given each record as it comes in: where a caller keeps it, or,
    if it must stop (the pipeline, on a SIGTERM), raises, and the workers are ended. ``done``:
    records of episodes already driven (a killed evaluation's), not driven again: each episode
    is seeded on its own, so the records are those of one uninterrupted evaluation."""
    episodes = protocol.episodes()
    filming = protocol.video_s > 0
    video = Path(tempfile.mkdtemp()) / f"{name}.mp4" if filming else None
    driven = {(r["scenario"], r["run"]) for r in done}
    jobs = [
        (i, run, seed, str(video) if filming and k == 0 else None)
        for k, (i, run, seed) in enumerate(episodes)
        if (i, run) not in driven
    ]
    bar = tqdm(total=len(episodes), initial=len(episodes) - len(jobs), desc=name, unit="episode")
    records = list(done)

    def received(record: dict) -> None:
        records.append(record)
        bar.update()
        after_episode(record)

    groups = groups_of(policy, protocol, jobs)
    if protocol.backend == "ray":
        _on_ray(policy, protocol, groups, filming, received)
    elif not jobs:
        pass
    elif protocol.workers <= 1:
        _start_worker(policy, protocol.env, filming, max(map(len, groups)))
        for group in groups:
            for record in _episodes(protocol, group):
                received(record)
        _worker.clear()
    else:  # spawn: a clean interpreter per worker, safe whatever threads torch started here
        context = multiprocessing.get_context("spawn")
        # A Pool, not a ProcessPoolExecutor: leaving its block on an exception (Ctrl-C, the
        # app's SIGTERM) terminates the workers, where an executor would first run every
        # queued episode to its end.
        start = (policy, protocol.env, filming, max(map(len, groups)))
        with context.Pool(min(protocol.workers, len(groups)), _start_worker, start) as pool:
            for records_of_group in pool.imap(_episodes_job, [(protocol, group) for group in groups]):
                for record in records_of_group:
                    received(record)
    bar.close()
    order = {(i, run): k for k, (i, run, _) in enumerate(episodes)}
    records.sort(key=lambda r: order[r["scenario"], r["run"]])
    return pd.DataFrame(records), video if video is not None and video.is_file() else None


class _RayEpisodeWorker:
    """A worker process's env and policy, as a Ray actor."""

    def __init__(self, policy: PolicySpec, env: dict, filming: bool, envs: int):
        _start_worker(policy, env, filming, envs)

    def run(self, protocol: Protocol, group: list[tuple]) -> list[dict]:
        return _episodes(protocol, group)


def _on_ray(
    policy: PolicySpec, protocol: Protocol, groups: list, filming: bool, received: Callable[[dict], None]
) -> None:
    try:
        import ray
        from ray.util import ActorPool
    except ImportError:
        raise ConfigError("evaluate on the Ray backend needs Ray: pip install -e '.[ray]'") from None
    if not ray.is_initialized():
        ray.init(address=protocol.ray_address, include_dashboard=False, log_to_driver=False)
    host = ray.remote(num_cpus=1)(_RayEpisodeWorker)
    envs = max(map(len, groups), default=1)
    workers = [
        host.remote(policy, protocol.env, filming, envs) for _ in range(max(1, min(protocol.workers, len(groups))))
    ]
    try:
        in_job_order = ActorPool(workers).map(lambda worker, group: worker.run.remote(protocol, group), groups)
        for records_of_group in in_job_order:
            for record in records_of_group:
                received(record)
    finally:
        for worker in workers:
            ray.kill(worker)
