"""The expert drives scenarios without infractions, in an EU and a multi-lane US town."""

from __future__ import annotations

import numpy as np
import pytest

from ia_bench.evaluation.episode import run_episode
from ia_bench.sim.autopilot import Autopilot
from ia_bench.sim.scenario import Scenario, scenario_suite
from ia_bench.sim.world import World


@pytest.mark.parametrize("town, index", [("town02", 0), ("town05", 1)])
def test_autopilot_crosses_intersections_without_infractions(town, index):
    world = World(town, "default", {"mode": "eval"})
    full = scenario_suite(world.town, 10, seed=0)[index]
    scenario = Scenario(full.start, full.lane, full.s, full.orders[:4])
    record = run_episode(world, Autopilot, np.random.default_rng(index), scenario)
    assert record.reason == "route_complete"
    assert record.intersections_crossed == 4 and record.lights_passed == 4
    assert record.red_lights == record.collisions_vehicle == record.collisions_pedestrian == record.collisions_static == 0
    assert record.mean_abs_rotation_deg < 5.0


@pytest.mark.slow
@pytest.mark.parametrize("town", ["town05", "town02", "town04", "town01", "unseen_eu", "unseen_us"])
def test_autopilot_on_the_whole_suite(town):
    """The issue's bar: >= 98% of intersections, no red light, no vehicle collision."""
    world = World(town, "default", {"mode": "eval"})
    records = [run_episode(world, Autopilot, np.random.default_rng([1, i]), s) for i, s in enumerate(scenario_suite(world.town, 10, seed=0))]
    crossed = sum(r.intersections_crossed for r in records)
    assert crossed >= 0.98 * sum(r.intersections_total for r in records)
    assert sum(r.red_lights for r in records) == 0 and sum(r.collisions_vehicle for r in records) == 0
