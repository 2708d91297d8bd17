"""Run one episode of the world with a policy and summarise it as a flat record."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np

from ia_bench.sim.scenario import Scenario
from ia_bench.sim.world import World

Policy = Callable[[], tuple[float, float, float]]  # reads the world, returns (steer, throttle, brake)


@dataclass
class EpisodeRecord:
    town: str
    scenario: int
    seed: int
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


def run_episode(world: World, make_policy: Callable[[World], Policy], rng: np.random.Generator,
                scenario: Scenario | None = None, scenario_index: int = -1, seed: int = -1) -> EpisodeRecord:
    """Reset ``world`` (with ``scenario``), drive ``make_policy(world)`` until the episode ends."""
    world.reset(rng, scenario)
    policy = make_policy(world)
    start = time.perf_counter()
    while True:
        result = world.step(*policy())
        if result.terminated or result.truncated:
            break
    wall = time.perf_counter() - start
    stats, counts = world.stats, world.stats.counts
    return EpisodeRecord(
        town=world.town.spec.name, scenario=scenario_index, seed=seed, reason=result.reason or "",
        steps=stats.steps, sim_time_s=round(stats.time, 3), wall_s=round(wall, 3), steps_per_s=round(stats.steps / max(wall, 1e-9), 1),
        distance_m=round(stats.distance, 2), intersections_crossed=counts["intersection_crossed"],
        intersections_total=len(scenario.orders) if scenario is not None else counts["intersection_crossed"],
        lights_passed=counts["light_passed"], red_lights=counts["red_light"],
        collisions_vehicle=counts["collision_vehicle"], collisions_pedestrian=counts["collision_pedestrian"],
        collisions_static=counts["collision_static"], pedestrians_encountered=counts["pedestrian_encountered"],
        pedestrians_passed=counts["pedestrian_passed"],
        mean_abs_rotation_deg=round(float(np.degrees(stats.abs_rotation_sum / max(stats.steps, 1))), 4),
    )
