"""The CARLA benchmark's tasks: goal-directed routes, LBC's rules (the goal's radius, the
timeout, NoCrash's collisions), the versioned route files, the scores, and bad inputs."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from conftest import CROSS, empty_world, force_light

from ia_bench.camera.spec import CameraSpec
from ia_bench.config import ConfigError
from ia_bench.env import EnvSpec
from ia_bench.evaluation.benchmark import (
    BENCHMARKS,
    ROUTE_KINDS,
    benchmark_tasks,
    density_counts,
    draw_routes,
    load_routes,
    road_length_km,
    success_metrics,
    timeout_s,
)
from ia_bench.evaluation.episode import run_episode
from ia_bench.evaluation.policies import AutopilotPolicy
from ia_bench.sim.autopilot import Autopilot
from ia_bench.sim.scenario import GOAL_RADIUS_M, Scenario
from ia_bench.sim.spec import TrafficSpec, WorldSpec, town_spec
from ia_bench.sim.town import build_town
from ia_bench.vocab import Manoeuvre

STRAIGHT = Scenario("r1c0:E", 0, 10.0, (Manoeuvre.STRAIGHT,), goal_s=30.0)


def test_a_goal_directed_route_ends_within_the_goals_radius_and_not_at_its_last_intersection():
    world = empty_world(CROSS, mode="eval")
    world.reset(np.random.default_rng(0), STRAIGHT)
    autopilot, crossed_at = Autopilot(world), None
    for step in range(2000):
        force_light(world.lights, world.light_ahead()[0], green=True)
        result = world.step(*autopilot())
        if world.stats.counts["intersection_crossed"] and crossed_at is None:
            crossed_at = step
        if result.terminated:
            break
    assert result.reason == "route_complete" and crossed_at is not None and step > crossed_at
    assert world.route.on_last_leg
    distance = np.hypot(STRAIGHT.goal_s - world.s, world.r)
    assert distance <= GOAL_RADIUS_M and distance > GOAL_RADIUS_M - 1.0  # done on arrival, not after
    town = build_town(town_spec(CROSS))
    assert world.stats.distance == pytest.approx(STRAIGHT.route_length_m(town) - GOAL_RADIUS_M, abs=1.5)


def test_a_goal_off_the_last_road_or_behind_the_start_is_refused_naming_goal_s():
    town = build_town(town_spec(CROSS))
    for goal in (1e4, 12.0):
        scenario = replace(STRAIGHT, goal_s=goal, orders=() if goal == 12.0 else STRAIGHT.orders)
        with pytest.raises(ConfigError, match="goal_s.*cannot be reached"):
            scenario.validate(town)
    with pytest.raises(ConfigError, match="highway loop"):
        Scenario("hw+:0", goal_s=50.0).validate(build_town(town_spec("town04")))


def test_the_timeout_is_the_route_at_5_kmh_plus_20_s():
    assert timeout_s(1000.0) == pytest.approx(3600.0 / 5.0 + 20.0)
    assert timeout_s(0.0) == 20.0


def test_a_route_out_of_time_ends_as_a_timeout_and_nocrash_ends_at_the_first_collision():
    blind = {"camera": CameraSpec(), "pixels": False}
    env = EnvSpec(town_spec(CROSS), TrafficSpec(vehicles=0, pedestrians=0), WorldSpec(mode="eval"), **blind).make()
    record = run_episode(env, AutopilotPolicy(), STRAIGHT, 0, max_steps=20, time_up="timeout")
    assert (record.reason, record.steps) == ("timeout", 20)

    class Rammer:  # full throttle down the road, into the car stopped ahead
        def reset(self, env, seed):
            traffic = env.world.traffic
            route = env.world.route
            traffic.route[0] = [route.leg.lane, route.next_leg().lane, route.next_leg(2).lane]
            traffic.s[0], traffic.speed[0], traffic.desired_speed[0] = 30.0, 0.0, 0.0
            traffic.position, traffic.heading = traffic.poses()

        def act(self, observation):
            return np.array([0.0, 1.0, 0.0])

    traffic = TrafficSpec(vehicles=1, pedestrians=0)
    env = EnvSpec(town_spec(CROSS), traffic, WorldSpec(mode="eval"), **blind).make()
    counted = run_episode(env, Rammer(), STRAIGHT, 0, max_steps=300)
    ended = run_episode(env, Rammer(), STRAIGHT, 0, max_steps=300, collision_ends=True)
    assert counted.collisions_vehicle >= 1 and counted.steps > ended.steps  # the evaluation world goes on
    assert (ended.reason, ended.collisions_vehicle) == ("collision", 1)


def test_the_route_files_hold_each_kinds_routes_drivable_to_their_goals():
    for name in ("town01", "town02"):
        town = build_town(town_spec(name))
        version, routes = load_routes(town)
        assert version >= 1 and set(routes) == set(ROUTE_KINDS)
        for kind, scenarios in routes.items():
            assert len(scenarios) == 25 and len({(s.start, s.orders) for s in scenarios}) == 25
            assert all(ROUTE_KINDS[kind].accepts(s.orders) and s.goal_s is not None for s in scenarios)
        assert all(o == Manoeuvre.STRAIGHT for s in routes["straight"] for o in s.orders)
        assert all(sum(o != Manoeuvre.STRAIGHT for o in s.orders) == 1 for s in routes["one_turn"])


def test_the_route_files_are_what_the_generator_draws_from_seed_0():
    """A file edited by hand, or a generator changed without a new version, fails here."""
    for name in ("town01", "town02"):
        town, rng = build_town(town_spec(name)), np.random.default_rng(0)
        drawn = {kind: tuple(draw_routes(town, spec, rng)) for kind, spec in ROUTE_KINDS.items()}
        assert drawn == load_routes(town)[1]


def test_a_route_found_on_the_last_allowed_draw_is_kept(monkeypatch):
    town = build_town(town_spec("town02"))
    routes = load_routes(town)[1]
    straight, turn = (replace(routes[k][0], goal_s=None) for k in ("straight", "one_turn"))
    draws = iter([straight] * 199 + [turn])  # 200 draws allowed for one route: only the last one turns
    monkeypatch.setattr("ia_bench.evaluation.benchmark.random_scenario", lambda *args: next(draws))
    (drawn,) = draw_routes(town, ROUTE_KINDS["one_turn"], np.random.default_rng(0), count=1)
    assert (drawn.start, drawn.orders) == (turn.start, turn.orders) and drawn.goal_s is not None


def test_each_task_is_its_routes_at_its_density_scaled_by_road_length():
    town = build_town(town_spec("town02"))
    scale = road_length_km(town) / 1.4  # CARLA's Town02: 1.4 km of road
    assert 1.0 < road_length_km(town) < 5.0
    assert density_counts(town, "empty") == (0, 0)
    assert density_counts(town, "regular") == (round(15 * scale), round(50 * scale))
    assert density_counts(town, "dense") == (round(70 * scale), round(150 * scale))
    tasks = benchmark_tasks("nocrash", "town02", TrafficSpec())
    assert list(tasks) == list(BENCHMARKS["nocrash"]) == ["empty", "regular", "dense"]
    dense = tasks["dense"]
    assert (dense.traffic.vehicles, dense.traffic.pedestrians) == density_counts(town, "dense")
    assert not dense.traffic.crossing_ahead and dense.suite.collision_ends and dense.suite.goal_directed
    assert (dense.town.name, dense.town.green_s, dense.town.junction_slots) == ("town02", 10.0, "arms")
    assert dense.suite.time_limits_s[0] == pytest.approx(
        timeout_s(dense.suite.scenarios[0].route_length_m(town)), abs=0.1
    )
    corl = benchmark_tasks("corl2017", "town02", TrafficSpec())
    assert corl["navigation_dynamic"].suite.scenarios == corl["navigation"].suite.scenarios
    assert not corl["navigation_dynamic"].suite.collision_ends  # CoRL2017 counts collisions, they do not fail


def test_scores_are_the_share_of_episodes_by_how_they_ended():
    reasons = ["route_complete", "route_complete", "timeout", "collision", "lost_route", "collision_static"]
    records = pd.DataFrame({"reason": reasons, "red_lights": [0, 1, 0, 0, 2, 0]})
    scores = success_metrics(records)
    assert scores["success_pct"] == pytest.approx(100 * 2 / 6)
    assert scores["timeout_pct"] == pytest.approx(100 / 6) and scores["collision_pct"] == pytest.approx(100 / 6)
    assert scores["off_road_pct"] == pytest.approx(100 * 2 / 6) and scores["red_light_pct"] == pytest.approx(
        100 * 2 / 6
    )


@pytest.mark.parametrize(
    ("name", "town", "message"),
    [("carla100", "town01", "no benchmark 'carla100'"), ("nocrash", "town05", "town 'town05' has no benchmark routes")],
)
def test_an_unknown_benchmark_or_a_town_without_routes_is_named(name, town, message):
    with pytest.raises(ConfigError, match=message):
        benchmark_tasks(name, town, TrafficSpec())
