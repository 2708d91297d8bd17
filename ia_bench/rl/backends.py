"""Where the Ape-X actors run: a backend builds them and hands ``train`` their rounds' reports.

* ``InlineBackend``: every actor in the learner's process, one round each in turn, the learner
  catching up after each round; deterministic for a seed, one core (the tests' default);
* ``ProcessBackend``: each actor in a worker process, all playing while the learner trains;
  still deterministic for a seed (below), every core busy (the mini scale's);
* ``RayBackend``: one Ray actor per Ape-X actor, on this machine or a cluster
  (``ray.init(address=...)``); free-running where ``apex.synchronised`` is false.

``rounds(weights, may_run, block)`` returns reports of finished rounds; ``weights()`` gives the
learner's current online weights for the rounds it starts.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import multiprocessing.connection
import os
import signal
import time
import traceback
from collections.abc import Callable

import numpy as np
import torch

from ia_bench.config import ConfigError
from ia_bench.rl.actor import Actor, Report
from ia_bench.rl.inputs import observer
from ia_bench.rl.learner import make_network
from ia_bench.rl.spec import ActorConfig, ApexSpec


def build_actor(config: ActorConfig, index: int, round_seed: int = 0, stream_starts: list[int] | None = None) -> Actor:
    """Actor ``index``; ``round_seed`` varies its env seeds across resumes of a run, whose
    streams continue at ``stream_starts`` (the replay's entries written so far)."""
    first = index * config.apex.envs_per_actor
    envs = [config.env_of(first + e).make() for e in range(config.apex.envs_per_actor)]
    seed = int(np.random.SeedSequence([config.seed, index, round_seed]).generate_state(1)[0])
    return Actor(
        index,
        envs,
        observer(config),
        make_network(config),
        config.actions,
        config.agent,
        config.apex.local_buffer,
        seed,
        stream_starts,
    )


def learner_threads(apex: ApexSpec) -> int:
    """The learner's torch threads in its process while the actors run: the cores the process
    backend's actors leave (at least one); the process's own elsewhere."""
    if apex.backend != "process":
        return torch.get_num_threads()
    return max(1, (os.cpu_count() or 1) - apex.actors * apex.actor_threads)


# Where actors and learner want more cores than there are, the learner runs first: the oracle's
# mini loop on 2 AVX2 cores, 171-182 env steps/s at equal niceness, 201-211 at 5, 198-217 at 10-19.
ACTOR_NICENESS = 5
CLOSE_TIMEOUT_S = 60.0  # for the actors to play out their rounds in flight when the loop ends, then killed


def _starts(written: list[int], apex: ApexSpec, index: int) -> list[int]:
    return written[index * apex.envs_per_actor : (index + 1) * apex.envs_per_actor]


class InlineBackend:
    def __init__(self, config: ActorConfig, round_seed: int, written: list[int]):
        self.apex = config.apex
        self.actors = [
            build_actor(config, i, round_seed, _starts(written, config.apex, i)) for i in range(config.apex.actors)
        ]
        self._next = 0

    def rounds(self, weights: Callable[[], dict], may_run: Callable[[], bool], block: bool = True) -> list[Report]:
        """The next actor's round (inline, the learner never lags: ``may_run`` always holds)."""
        actor = self.actors[self._next]
        self._next = (self._next + 1) % len(self.actors)
        actor.set_weights(weights())
        return [actor.run(self.apex.sync_every)]

    def close(self) -> None:
        pass


def _worker(
    config: ActorConfig,
    index: int,
    round_seed: int,
    stream_starts: list[int],
    threads: int,
    weights: dict[str, torch.Tensor],
    connection,
) -> None:
    """A ProcessBackend actor: a round's steps in (its weights waiting in ``weights``, shared
    memory), the round's Report out, until None; an exception goes back as its traceback, for
    the learner's process to raise. Its process yields the cores to the learner's
    (``ACTOR_NICENESS``): the learner sets the loop's pace. It ignores SIGTERM: the learner's
    process ends it, after checkpointing on a SIGTERM of its own (one sent to the whole process
    group included)."""
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    os.nice(ACTOR_NICENESS)
    torch.set_num_threads(threads)
    try:
        actor = build_actor(config, index, round_seed, stream_starts)
        connection.send(("ready", None))
        while (steps := connection.recv()) is not None:
            actor.set_weights(weights)
            connection.send(("report", actor.run(steps)))
    except Exception:
        with contextlib.suppress(OSError):  # the learner's process has gone already (another actor's failure ended it)
            connection.send(("error", traceback.format_exc()))


class ProcessBackend:
    """Each actor in its own process (``apex.actor_threads`` torch threads each), the learner in
    this one, overlapped and still deterministic for a seed:

        call k:  as each actor's round k - 1 arrives, start its round k with the current weights;
                 return round k - 1's reports, in the actors' order  (the learner then trains on
                 them while round k plays)

    so round k always plays with the weights that learned from rounds 0 .. k - 2, whatever the
    timing: one round staler than inline, which Ape-X's actors are anyway. An actor done first
    plays on while the others finish, rather than idling at a barrier. The actors are
    spawned (not forked: torch's thread pools do not survive a fork). While they run, the
    learner's torch threads are the cores the actors leave (at least one): threads beyond the
    cores wait on each other (measured on 2 AVX2 cores beside a 2-thread job: the mini learner
    6.5 updates/s on 2 threads, 12.9 on one).

    Each actor's weights live in shared memory that both processes map once: the learner
    copies the round's weights in and sends the round's steps. A round's weights sent through
    the pipe instead cost one new shared-memory file, file descriptor and authenticated socket
    handshake per tensor, ~8% of an actor's time in the mini loop (py-spy, 2 EPYC cores). The
    learner writes an actor's copy only between that actor's rounds (after its report, before
    its next start), and the actor reads it only at a round's start: no round sees a torn copy."""

    def __init__(self, config: ActorConfig, round_seed: int, written: list[int]):
        self.apex = config.apex
        self._learner_threads = torch.get_num_threads()
        torch.set_num_threads(learner_threads(config.apex))
        context = multiprocessing.get_context("spawn")
        template = make_network(config).state_dict()
        self.weights = [
            {k: torch.empty_like(v).share_memory_() for k, v in template.items()} for _ in range(config.apex.actors)
        ]
        self.connections, self.processes = [], []
        for i in range(config.apex.actors):
            mine, theirs = context.Pipe()
            starts = _starts(written, config.apex, i)
            process = context.Process(
                target=_worker,
                name=f"ia_bench-actor-{i}",
                daemon=True,
                args=(config, i, round_seed, starts, config.apex.actor_threads, self.weights[i], theirs),
            )
            process.start()
            theirs.close()  # the worker's end lives in the worker alone: its death reads as EOF here
            self.connections.append(mine)
            self.processes.append(process)
        self._in_flight = False
        try:
            for i in range(len(self.connections)):
                self._receive(i, "ready")
        except BaseException:
            self.close()
            raise

    def _receive(self, i: int, expected: str):
        try:
            kind, payload = self.connections[i].recv()
        except EOFError:
            raise RuntimeError(f"actor {i}'s process died (exit code {self.processes[i].exitcode})") from None
        if kind != expected:
            raise RuntimeError(
                f"actor {i} failed:\n{payload}" if kind == "error" else f"actor {i} sent {kind!r}, not {expected!r}"
            )
        return payload

    def _start(self, i: int, weights: dict) -> None:
        for name, shared in self.weights[i].items():
            shared.copy_(weights[name])
        self.connections[i].send(self.apex.sync_every)

    def rounds(self, weights: Callable[[], dict], may_run: Callable[[], bool], block: bool = True) -> list[Report]:
        """Every actor's last round, each actor's next one started as its report arrives
        (``may_run`` always holds: the learner is never more than one round behind)."""
        current = weights()
        if not self._in_flight:  # the first call: round 0, with the initial weights, before anything else
            for i in range(len(self.connections)):
                self._start(i, current)
            self._in_flight = True
        reports: dict[int, Report] = {}
        while len(reports) < len(self.connections):
            waiting = [c for i, c in enumerate(self.connections) if i not in reports]
            for connection in multiprocessing.connection.wait(waiting):
                i = self.connections.index(connection)
                reports[i] = self._receive(i, "report")
                self._start(i, current)
        return [reports[i] for i in range(len(self.connections))]

    def close(self) -> None:
        """Ends the actors: each plays out its round in flight and takes the None after it. Its
        report is read here and dropped: an actor blocks on sending it (a round's transitions
        fill the pipe), and one never read would never see the None, only a kill."""
        deadline = time.monotonic() + CLOSE_TIMEOUT_S
        for connection in self.connections:
            with contextlib.suppress(BrokenPipeError, OSError):
                connection.send(None)
        for connection, process in zip(self.connections, self.processes):
            while process.is_alive() and time.monotonic() < deadline:
                try:
                    if connection.poll(0.05):
                        connection.recv()  # the round in flight's report
                except (EOFError, OSError):  # the actor has gone
                    process.join(timeout=0.05)
            if process.is_alive():
                process.kill()  # it ignores SIGTERM
            process.join()
            connection.close()
        torch.set_num_threads(self._learner_threads)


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
            raise ConfigError(
                f"apex.actors: {config.apex.actors} actors, but the Ray cluster has {available} CPUs (one per actor)"
            )
        host = ray.remote(num_cpus=1)(_RayActorHost)
        self.actors = [
            host.remote(config, i, round_seed, _starts(written, config.apex, i)) for i in range(config.apex.actors)
        ]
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


BACKENDS = {"inline": InlineBackend, "process": ProcessBackend, "ray": RayBackend}
