"""The expert drives scenarios without infractions, in an EU and a multi-lane US town."""

from __future__ import annotations

import pytest

from ia_bench.env import UrbanDrivingEnv
from ia_bench.evaluation.episode import run_episode
from ia_bench.evaluation.policies import AutopilotPolicy
from ia_bench.evaluation.suites import load_suite
from ia_bench.sim.scenario import Scenario


@pytest.mark.parametrize("town, index", [("town02", 0), ("town05", 1)])
def test_autopilot_crosses_intersections_without_infractions(town, index):
    env = UrbanDrivingEnv(town, "default", {"mode": "eval"})
    full = load_suite(town).scenarios[index]
    scenario = Scenario(full.start, full.lane, full.s, full.orders[:4])
    record = run_episode(env, AutopilotPolicy(), scenario, seed=index)
    assert record.reason == "route_complete"
    assert record.intersections_crossed == 4 and record.lights_passed == 4
    assert (
        record.red_lights == record.collisions_vehicle == record.collisions_pedestrian == record.collisions_static == 0
    )
    assert record.mean_abs_rotation_deg < 5.0


@pytest.mark.slow
@pytest.mark.parametrize("town", ["town05", "town02", "town04", "town01", "unseen_eu", "unseen_us"])
def test_autopilot_on_the_whole_suite(town):
    """The issue's bar: >= 98% of intersections, no red light, no vehicle collision."""
    env = UrbanDrivingEnv(town, "default", {"mode": "eval"})
    records = [run_episode(env, AutopilotPolicy(), s, seed=i) for i, s in enumerate(load_suite(town).scenarios)]
    crossed = sum(r.intersections_crossed for r in records)
    assert crossed >= 0.98 * sum(r.intersections_total for r in records)
    assert sum(r.red_lights for r in records) == 0 and sum(r.collisions_vehicle for r in records) == 0
