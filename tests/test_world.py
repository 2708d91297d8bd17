"""The world: each termination, each reward term, affordances at known states, the
evaluation mode's bookkeeping, determinism."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import CROSS, empty_world, force_light, start_on

from ia_bench.sim.autopilot import Autopilot
from ia_bench.sim.spec import RewardSpec
from ia_bench.sim.world import LIGHT_TYPES, World, reward_terms
from ia_bench.vocab import Command, LightState


def drive(world, action, seconds):
    for _ in range(int(seconds / world.spec.dt)):
        result = world.step(*action)
        if result.terminated or result.truncated:
            return result
    return result


def test_collision_with_a_vehicle_ends_training_episodes():
    world = World(CROSS, {"vehicles": 1, "pedestrians": 0}, {"mode": "train"})
    start_on(world, s=5.0)
    traffic = world.traffic
    traffic.route[0] = [world.route.leg.lane, world.route.next_leg().lane, world.route.next_leg(2).lane]
    traffic.s[0], traffic.speed[0], traffic.desired_speed[0] = 25.0, 0.0, 0.0
    traffic.position, traffic.heading = traffic.poses()
    force_light(world.lights, world.light_ahead()[0], green=True)
    result = drive(world, (0.0, 1.0, 0.0), 10.0)
    assert result.terminated and result.reason == "collision_vehicle"
    assert result.reward_terms["terminal"] == -1.0


def test_running_a_red_light_ends_training_episodes_and_is_counted_in_evaluation():
    for mode in ("train", "eval"):
        world = empty_world(mode=mode)
        start_on(world, s=10.0)
        app, _ = world.light_ahead()
        red_light = 0
        for _ in range(60):
            force_light(world.lights, app, green=False)
            result = world.step(0.0, 1.0, 0.0)
            red_light += result.events["red_light"]
            if result.terminated:
                break
        assert red_light == 1
        assert result.terminated == (mode == "train") and (mode == "eval" or result.reason == "red_light")


def test_leaving_the_trajectory_ends_training_episodes():
    world = empty_world()
    start_on(world, s=5.0)
    result = drive(world, (1.0, 0.6, 0.0), 10.0)
    assert result.terminated and result.reason == "off_route"
    assert abs(result.affordances.lateral_distance) > world.spec.reward.d_max_m


def test_standing_still_for_no_reason_is_stuck_but_not_at_a_red_light():
    world = empty_world(stuck_s=3.0)
    start_on(world, s=2.0)  # the stop line is > 40 m away: nothing to wait for
    force_light(world.lights, world.light_ahead()[0], green=True)
    result = drive(world, (0.0, 0.0, 0.0), 5.0)
    assert result.terminated and result.reason == "stuck"
    world = empty_world(stuck_s=3.0)
    start_on(world, s=35.0)  # just before a red light: waiting is right
    app, _ = world.light_ahead()
    for _ in range(50):
        force_light(world.lights, app, green=False)
        result = world.step(0.0, 0.0, 1.0)
    assert not result.terminated


def test_hitting_a_pedestrian():
    world = empty_world()
    start_on(world, s=5.0)
    force_light(world.lights, world.light_ahead()[0], green=True)
    world.ego.speed = 8.0
    ahead = world.ego.position + 8.0 * np.array([np.cos(world.ego.heading), np.sin(world.ego.heading)])
    side = np.array([-np.sin(world.ego.heading), np.cos(world.ego.heading)])
    world.pedestrians.spawn_crossing(ahead - 0.5 * side, ahead + 6.0 * side)  # crossing, too close to stop for
    result = drive(world, (0.0, 1.0, 0.0), 3.0)
    assert result.terminated and result.reason == "collision_pedestrian"


def test_reward_terms_at_known_states():
    spec, vmax = RewardSpec(), 40 / 3.6
    at_desired = reward_terms(8.0, 8.0, vmax, 0.0, 0.0, spec, False)
    assert at_desired == {"speed": 1.0, "position": 0.0, "rotation": 0.0, "terminal": 0.0}
    assert reward_terms(4.0, 8.0, vmax, 0.0, 0.0, spec, False)["speed"] == pytest.approx(0.5)
    assert reward_terms(8.0 + vmax / 2, 8.0, vmax, 0.0, 0.0, spec, False)["speed"] == pytest.approx(0.5)
    assert reward_terms(0.0, 0.0, vmax, 0.0, 0.0, spec, False)["speed"] == 1.0  # stopped where it should
    assert reward_terms(5.0, 5.0, vmax, 1.0, 0.0, spec, False)["position"] == pytest.approx(-0.5)
    assert reward_terms(5.0, 5.0, vmax, -3.0, 0.0, spec, False)["position"] == -1.0
    assert reward_terms(5.0, 5.0, vmax, 0.0, np.deg2rad(15), spec, False)["rotation"] == pytest.approx(-0.5)
    no_angle = RewardSpec(angle_term=False)
    assert reward_terms(5.0, 5.0, vmax, 0.0, 0.3, no_angle, False)["rotation"] == 0.0
    assert reward_terms(5.0, 5.0, vmax, 0.0, 0.0, spec, True)["terminal"] == -1.0


def test_desired_speed_falls_before_a_red_light_and_is_constant_in_the_ablation():
    world = empty_world()
    start_on(world, s=30.0)
    app, gap = world.light_ahead()
    force_light(world.lights, app, green=False)
    result = world.step(0.0, 0.0, 0.0)
    rw = world.spec.reward
    expected = world.spec.max_speed * (gap - rw.stop_buffer_m) / (rw.slow_down_distance_m - rw.stop_buffer_m)
    assert result.desired_speed == pytest.approx(expected, rel=1e-3)
    kinematic = empty_world(reward={"stop_profile": "kinematic"})
    start_on(kinematic, s=30.0)
    force_light(kinematic.lights, app, green=False)
    result = kinematic.step(0.0, 0.0, 0.0)
    assert result.desired_speed == pytest.approx(
        min(world.spec.max_speed, np.sqrt(2 * rw.comfort_decel_mps2 * (gap - rw.stop_buffer_m))), rel=1e-3
    )
    # the autopilot keeps its own (linear) rule
    assert Autopilot(kinematic).target_speed() == pytest.approx(expected, rel=1e-3)
    constant = empty_world(reward={"adaptive_speed": False})
    start_on(constant, s=30.0)
    force_light(constant.lights, app, green=False)
    assert constant.step(0.0, 0.0, 0.0).desired_speed == pytest.approx(world.spec.max_speed)


def test_affordances_at_a_known_pose():
    world = empty_world()
    start_on(world, s=20.0)
    app, _ = world.light_ahead()
    force_light(world.lights, app, green=False)
    lane = world.town.hw_lanes[world.route.leg.lane]
    world.ego.position = lane.position(20.0, 0.5)
    world.ego.heading = lane.heading_at(20.0) + 0.1
    a = world.step(0.0, 0.0, 0.0).affordances
    assert a.light_present and not a.light_green and a.light_state == LightState.RED
    assert a.light_type == LIGHT_TYPES["eu"]
    assert a.light_distance == pytest.approx(
        world.town.topology.stop_s[world.route.leg.lane] - 20.0 - world.ego.LENGTH / 2, abs=1e-6
    )
    assert a.lateral_distance == pytest.approx(0.5, abs=1e-6) and a.rotation == pytest.approx(0.1, abs=1e-6)
    assert not a.in_intersection and a.command == Command.FOLLOW_LANE


def test_same_seed_same_world():
    def trajectory(seed):
        world = World(CROSS, "default", {"mode": "train"})
        world.reset(np.random.default_rng(seed))
        pilot = Autopilot(world)
        for _ in range(200):
            world.step(*pilot())
        return np.concatenate([world.ego.position, world.traffic.position.ravel(), world.pedestrians.position.ravel()])

    assert np.array_equal(trajectory(5), trajectory(5))
    assert not np.array_equal(trajectory(5), trajectory(6))


def test_off_road_ends_evaluation_episodes_which_count_instead_of_ending():
    world = empty_world(mode="eval")
    start_on(world, s=5.0)
    force_light(world.lights, world.light_ahead()[0], green=True)
    result = drive(world, (-1.0, 0.5, 0.0), 20.0)  # hard right, over the kerb
    assert result.terminated and result.reason == "collision_static"
    assert world.stats.counts["off_route"] == 0  # evaluation does not end episodes for that


def test_training_episodes_are_truncated_at_the_time_limit():
    world = World(CROSS, {"vehicles": 0, "pedestrians": 0}, {"mode": "train", "episode_s": 3.0})
    world.reset(np.random.default_rng(0))
    pilot = Autopilot(world)
    for _ in range(40):
        result = world.step(*pilot())
        if result.terminated or result.truncated:
            break
    assert result.truncated and not result.terminated and result.reason == "timeout"
    assert world.t == pytest.approx(3.0)


def test_desired_speed_respects_the_turn_ahead_unless_the_option_is_off():
    """With ``curve_speed`` the desired speed is capped by sqrt(a_lat R + 2 a d) before a right
    turn (R the connector's radius, d the distance to it); without, the paper's maximum."""
    for capped in (True, False):
        world = empty_world(reward={"curve_speed": capped})
        start_on(world, s=50.0, orders=("right",))
        app, _gap = world.light_ahead()
        force_light(world.lights, app, green=True)
        result = world.step(0.0, 0.0, 0.0)
        turn = world.route.next_leg().lane
        radius = world.town.hw_lanes[turn].radius
        distance = world.town.table.length[world.route.leg.lane] - world.s
        rw = world.spec.reward
        expected = np.sqrt(rw.curve_lateral_accel_mps2 * radius + 2.0 * rw.comfort_decel_mps2 * distance)
        assert expected < world.spec.max_speed  # the case is one where the cap matters
        assert result.desired_speed == pytest.approx(expected if capped else world.spec.max_speed, rel=1e-6)
        assert Autopilot(world).target_speed() == pytest.approx(expected, rel=1e-6)  # the autopilot always respects it
