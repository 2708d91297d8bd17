"""The test protocol (the paper, Section 5): every scenario of a suite, ``runs`` times each,
with the weather drawn from the test weathers and the traffic reset, all from the seed; in
evaluation mode only going off-road (or the time limit) ends an episode, infractions are
counted. Episodes run in worker processes (``backend="processes"``) or Ray actors
(``backend="ray"``, on this machine or a cluster), each of which builds its own env and policy
once. Same seed, same records, with any number of workers and either backend.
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
from ia_bench.evaluation.episode import EpisodeRecord, Policy, run_episode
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
        return [
            (i, run, int(np.random.SeedSequence([self.seed, i, run]).generate_state(1)[0]))
            for i in indices
            for run in range(self.runs)
        ]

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
        """Episode (``index``, ``run``) driven as this protocol drives it: the suite's time limit,
        what a time-up is called, whether a collision ends it. ``frames``: the human views of its
        first ``video_s``; ``watch``: see :func:`run_episode`. Every caller (the evaluate stage,
        the trace, the perception check) goes through here, so none drives a different episode."""
        max_steps, time_up = self.suite.time_limit(index, env.world.spec.dt)
        return run_episode(
            env,
            policy,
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


_worker: dict = {}


def _start_worker(policy: PolicySpec, env: EnvSpec, filming: bool) -> None:
    torch.set_num_threads(1)  # one core per worker process
    _worker.update(policy=policy.build(), env=env.make(render_mode="rgb_array" if filming else None))


def _episode(protocol: Protocol, index: int, run: int, seed: int, video: str | None) -> dict:
    frames = [] if video else None
    record = protocol.drive(_worker["env"], _worker["policy"], index, run, seed, frames)
    if video and frames:
        write_mp4(frames, video)
    return record.as_dict()


def _episode_job(job: tuple) -> dict:
    return _episode(*job)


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

    if protocol.backend == "ray":
        _on_ray(policy, protocol, jobs, filming, received)
    elif not jobs:
        pass
    elif protocol.workers <= 1:
        _start_worker(policy, protocol.env, filming)
        for job in jobs:
            received(_episode(protocol, *job))
        _worker.clear()
    else:  # spawn: a clean interpreter per worker, safe whatever threads torch started here
        context = multiprocessing.get_context("spawn")
        # A Pool, not a ProcessPoolExecutor: leaving its block on an exception (Ctrl-C, the
        # app's SIGTERM) terminates the workers, where an executor would first run every
        # queued episode to its end.
        with context.Pool(min(protocol.workers, len(jobs)), _start_worker, (policy, protocol.env, filming)) as pool:
            for record in pool.imap(_episode_job, [(protocol, *job) for job in jobs]):
                received(record)
    bar.close()
    order = {(i, run): k for k, (i, run, _) in enumerate(episodes)}
    records.sort(key=lambda r: order[r["scenario"], r["run"]])
    return pd.DataFrame(records), video if video is not None and video.is_file() else None


class _RayEpisodeWorker:
    """A worker process's env and policy, as a Ray actor."""

    def __init__(self, policy: PolicySpec, env: dict, filming: bool):
        _start_worker(policy, env, filming)

    def run(self, protocol: Protocol, *job) -> dict:
        return _episode(protocol, *job)


def _on_ray(
    policy: PolicySpec, protocol: Protocol, jobs: list, filming: bool, received: Callable[[dict], None]
) -> None:
    try:
        import ray
        from ray.util import ActorPool
    except ImportError:
        raise ConfigError("evaluate on the Ray backend needs Ray: pip install -e '.[ray]'") from None
    if not ray.is_initialized():
        ray.init(address=protocol.ray_address, include_dashboard=False, log_to_driver=False)
    host = ray.remote(num_cpus=1)(_RayEpisodeWorker)
    workers = [host.remote(policy, protocol.env, filming) for _ in range(max(1, min(protocol.workers, len(jobs))))]
    try:
        in_job_order = ActorPool(workers).map(lambda worker, job: worker.run.remote(protocol, *job), jobs)
        for record in in_job_order:
            received(record)
    finally:
        for worker in workers:
            ray.kill(worker)
