"""Drive an episode of the env with a policy and summarise it as a flat record."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Protocol

import numpy as np

from ia_bench.env import UrbanDrivingEnv
from ia_bench.sim.scenario import Scenario

# What NoCrash's "any collision" adds to the evaluation world's ends (off the road already ends it).
COLLISIONS = ("collision_vehicle", "collision_pedestrian")


class Policy(Protocol):
    """What the protocol drives: told of each new episode, then asked for a control per step."""

    def reset(self, env: UrbanDrivingEnv, seed: int) -> None: ...

    def act(self, observation: dict) -> np.ndarray:  # [steer, throttle, brake]
        ...


@dataclass
class EpisodeRecord:
    town: str
    scenario: int
    run: int
    seed: int
    weather: str
    reason: str
    steps: int
    sim_time_s: float
    wall_s: float
    steps_per_s: float
    distance_m: float
    intersections_crossed: int
    intersections_total: int
    lights_passed: int
    red_lights: int
    collisions_vehicle: int
    collisions_pedestrian: int
    collisions_static: int
    pedestrians_encountered: int
    pedestrians_passed: int
    mean_abs_rotation_deg: float

    def as_dict(self) -> dict:
        return asdict(self)


class Episode:
    """One episode under way: ``env`` reset with ``scenario`` and ``seed`` (weather, traffic),
    then ``step``ped with a control per observation until ``over``, and summarised by
    ``record``. It ends where the env ends it, at ``max_steps`` (the record's reason then
    ``time_up``: a suite's duration, a route's timeout), or with ``collision_ends`` (NoCrash) at
    the first collision, as ``"collision"``. With ``frames``, the first ``film_steps`` human
    views go there; ``watch`` is shown each (observation, info) the policy acts on. The
    protocol drives several at once in one worker (``ia_bench.evaluation.protocol``)."""

    def __init__(
        self,
        env: UrbanDrivingEnv,
        scenario: Scenario | None,
        seed: int,
        scenario_index: int = -1,
        run: int = 0,
        max_steps: int | None = None,
        frames: list | None = None,
        film_steps: int = 0,
        watch: Callable[[dict, dict], None] | None = None,
        time_up: str = "duration",
        collision_ends: bool = False,
    ):
        self.env, self.scenario, self.seed, self.scenario_index, self.run = env, scenario, seed, scenario_index, run
        self.max_steps, self.frames, self.film_steps, self.watch = max_steps, frames, film_steps, watch
        self.time_up, self.collision_ends = time_up, collision_ends
        self.observation, self.info = env.reset(seed=seed, options={"scenario": scenario})
        self.start, self.reason, self.over, self.wall = time.perf_counter(), "", False, 0.0
        self._next()

    def step(self, control: np.ndarray) -> None:
        self.observation, _, terminated, truncated, self.info = self.env.step(control)
        if terminated or truncated:
            self._end(self.info["reason"] or "")
        elif self.collision_ends and any(self.env.world.stats.counts[k] for k in COLLISIONS):
            self._end("collision")
        else:
            self._next()

    def _next(self) -> None:
        """Before the policy acts: the time limit, else the film and the watcher."""
        if self.max_steps is not None and self.env.world.stats.steps >= self.max_steps:
            self._end(self.time_up)
            return
        if self.frames is not None and len(self.frames) < self.film_steps:
            self.frames.append(self.env.render())
        if self.watch is not None:
            self.watch(self.observation, self.info)

    def _end(self, reason: str) -> None:
        self.reason, self.over, self.wall = reason, True, time.perf_counter() - self.start

    def record(self) -> EpisodeRecord:
        world = self.env.world
        stats, counts = world.stats, world.stats.counts
        return EpisodeRecord(
            town=world.town.spec.name,
            scenario=self.scenario_index,
            run=self.run,
            seed=self.seed,
            weather=self.info["weather"],
            reason=self.reason,
            steps=stats.steps,
            sim_time_s=round(stats.time, 3),
            wall_s=round(self.wall, 3),
            steps_per_s=round(stats.steps / max(self.wall, 1e-9), 1),
            distance_m=round(stats.distance, 2),
            intersections_crossed=counts["intersection_crossed"],
            intersections_total=len(self.scenario.orders)
            if self.scenario is not None
            else counts["intersection_crossed"],
            lights_passed=counts["light_passed"],
            red_lights=counts["red_light"],
            collisions_vehicle=counts["collision_vehicle"],
            collisions_pedestrian=counts["collision_pedestrian"],
            collisions_static=counts["collision_static"],
            pedestrians_encountered=counts["pedestrian_encountered"],
            pedestrians_passed=counts["pedestrian_passed"],
            mean_abs_rotation_deg=round(float(np.degrees(stats.abs_rotation_sum / max(stats.steps, 1))), 4),
        )


def run_episode(env: UrbanDrivingEnv, policy: Policy, scenario: Scenario | None, seed: int, **options) -> EpisodeRecord:
    """An :class:`Episode` (``options``: its keyword arguments) driven by ``policy`` to its end."""
    return drive(Episode(env, scenario, seed, **options), policy)


def drive(episode: Episode, policy: Policy) -> EpisodeRecord:
    """``episode`` driven by ``policy``, told of it first, to its end."""
    policy.reset(episode.env, episode.seed)
    while not episode.over:
        episode.step(policy.act(episode.observation))
    return episode.record()
