"""Background traffic: IDM stops at red lines, behind stopped leaders, for pedestrians;
lane changes where routes need them; no overlaps in a busy town."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import far_ego, force_light

from ia_bench.sim.idm import FAR
from ia_bench.sim.lights import TrafficLights
from ia_bench.sim.spec import TrafficSpec, town_spec
from ia_bench.sim.town import LaneKind, build_town
from ia_bench.sim.traffic import BackgroundTraffic, Occupant
from ia_bench.vocab import Manoeuvre

NO_CROSSERS = (np.zeros((0, 2)), np.zeros((0, 2)))


def setup(town, count, lane, s_list, speed):
    traffic = BackgroundTraffic(town, TrafficSpec(), np.random.default_rng(0), count)
    app = town.lanes[lane].approach
    connector = town.approaches[app].connectors[next(iter(town.approaches[app].connectors))][0]
    for i, s in enumerate(s_list):
        traffic.route[i] = [lane, connector, town.lanes[connector].successors[0]]
        traffic.s[i], traffic.speed[i] = s, speed
    lights = TrafficLights(
        town.spec,
        np.array([a.intersection for a in town.approaches]),
        np.array([a.arm for a in town.approaches]),
        np.random.default_rng(0),
    )
    return traffic, lights, app


def approach_lane(town):
    return next(lane.index for lane in town.lanes if lane.kind == LaneKind.ROAD and lane.approach >= 0)


def test_idm_stops_at_a_red_stop_line(cross_town):
    lane = approach_lane(cross_town)
    traffic, lights, app = setup(cross_town, 1, lane, [2.0], 11.0)
    stop_s = cross_town.topology.stop_s[lane]
    for _ in range(150):
        force_light(lights, app, green=False)
        traffic.step(0.1, lights, NO_CROSSERS, far_ego(cross_town))
        assert traffic.s[0] + traffic.length[0] / 2 <= stop_s  # never over the line
    assert traffic.speed[0] < 0.05 and stop_s - (traffic.s[0] + traffic.length[0] / 2) < 4.0


def test_idm_stops_behind_a_stopped_leader_without_touching(cross_town):
    lane = approach_lane(cross_town)
    traffic, lights, app = setup(cross_town, 2, lane, [5.0, 30.0], 11.0)
    traffic.desired_speed[1] = traffic.speed[1] = 0.0  # a broken-down car
    for _ in range(300):
        force_light(lights, app, green=True)
        traffic.step(0.1, lights, NO_CROSSERS, far_ego(cross_town))
        gap = traffic.s[1] - traffic.s[0] - traffic.length[0]
        assert gap > 0.5
    assert traffic.speed[0] < 0.05 and gap < 2 * TrafficSpec().idm_min_gap_m


def test_idm_stops_for_a_pedestrian_in_the_lane(cross_town):
    lane = approach_lane(cross_town)
    traffic, lights, app = setup(cross_town, 1, lane, [2.0], 11.0)
    pedestrian, _ = cross_town.table.pose(np.array([lane]), np.array([35.0]), 0.3)
    crossers = (pedestrian, np.array([[0.0, 1.0]]))
    for _ in range(150):
        force_light(lights, app, green=True)
        traffic.step(0.1, lights, crossers, far_ego(cross_town))
        assert traffic.s[0] + traffic.length[0] / 2 < 35.0
    assert traffic.speed[0] < 0.05


def test_a_car_just_inside_one_connector_blocks_the_others_leaving_its_lane(cross_town):
    """Measured: the ego, braking 1-2 m into a right turn, was hit from behind by a car going
    straight from the same lane (town02's scenario 6): connectors leaving one lane overlap at
    first, and that car's path held no one."""
    topo, table = cross_town.topology, cross_town.table
    turn = next(c for c in range(len(cross_town.lanes)) if topo.siblings[c, 0] >= 0)
    other, lane = int(topo.siblings[turn, 0]), int(topo.departs_from[turn])
    length = float(table.length[lane])

    def follower_with_the_ego_standing_at(ego_s):
        """The furthest the car coming up behind gets along the other connector in 20 s."""
        traffic, lights, app = setup(cross_town, 1, lane, [length - 30.0], 8.0)
        traffic.route[0] = [lane, other, topo.successor[other]]
        position, _ = table.pose(np.array([turn]), np.array([ego_s]), 0.0)
        base = np.array([-ego_s, table.length[turn] - ego_s, 1e6, 1e6])
        ego = Occupant(
            np.array([turn]),
            np.array([ego_s]),
            4.6,
            0.0,
            np.array([turn, topo.successor[turn], -1, -1]),
            base,
            position[0],
            60.0,
        )
        furthest = -np.inf
        for _ in range(200):
            force_light(lights, app, green=True)
            traffic.step(0.1, lights, NO_CROSSERS, ego)
            if traffic.route[0, 0] == other:
                furthest = max(furthest, traffic.s[0] + 0.5 * traffic.length[0])
        return furthest

    assert follower_with_the_ego_standing_at(3.0) < 3.0 - 2.3  # it stops behind the ego's rear bumper
    assert follower_with_the_ego_standing_at(12.0) > 12.0  # past the overlap, the ego is no one's leader there


def test_drivers_keep_a_band_clear_of_pedestrians_wider_off_centre_and_for_those_walking_in(cross_town):
    """Measured: the autopilot, cutting a corner 0.8 m off centre, hit a pedestrian who
    waited 1.66 m from the lane centre, just outside a centred car's band; and one, held
    at 1.64 m while the car came on, was hit when the car began its turn 2 m before it."""
    lane = approach_lane(cross_town)
    traffic, lights, _ = setup(cross_town, 0, lane, [], 0.0)
    table = cross_town.table

    def seen(ego_s, pedestrian_s, pedestrian_r, lateral, walking_in=True):
        """The ego's pedestrian gap, and whether the pedestrian holds for it (driving at 6 m/s)."""
        centre, _ = table.pose(np.array([lane]), np.array([ego_s]), 0.0)
        pedestrian, heading = table.pose(np.array([lane]), np.array([pedestrian_s]), pedestrian_r)
        inward = -np.sign(pedestrian_r) * np.column_stack([-np.sin(heading), np.cos(heading)])  # towards the centre
        ego = Occupant(
            np.array([lane]),
            np.array([ego_s]),
            4.6,
            6.0,
            np.full(4, lane),
            np.array([-ego_s, 1e6, 1e6, 1e6]),
            centre[0],
            60.0,
            lateral,
        )
        perception = traffic.step(0.1, lights, (pedestrian, inward if walking_in else -inward), ego)
        return perception.pedestrian_gap, bool(perception.hold[0])

    bumper_gap = 20.0 - 10.0 - 2.3
    assert seen(10.0, 20.0, 1.7, lateral=0.0, walking_in=False) == (FAR, False)  # walking away: passed
    assert seen(10.0, 20.0, 1.7, lateral=0.0) == (
        pytest.approx(bumper_gap),
        False,
    )  # walking in: an obstacle, it walks on
    assert seen(10.0, 20.0, 2.5, lateral=0.0) == (FAR, True)  # further out: it waits, 0.9 m clear of the band
    assert seen(10.0, 20.0, 2.5, lateral=0.8) == (
        pytest.approx(bumper_gap),
        False,
    )  # 0.8 m off centre: the band is wider
    assert (
        seen(10.0, 20.0, 2.5, lateral=0.0)[1] and not seen(10.0, 40.0, 2.5, lateral=0.0)[1]
    )  # it holds only within the stopping zone
    assert seen(10.0, 9.0, 0.5, lateral=0.0)[0] == 0.0  # at the car's flank: it does not move off
    assert seen(10.0, 7.0, 0.5, lateral=0.0)[0] == FAR  # behind its rear bumper: no obstacle


def test_vehicles_change_lanes_where_their_route_needs_it(small_town):
    topo = small_town.topology
    left_turns = [
        c for app in small_town.approaches for c in app.connectors.get(Manoeuvre.LEFT, []) if len(app.connectors) > 1
    ]
    connector = left_turns[0]
    lane0 = int(topo.departs_from[connector])
    lane1 = int(topo.right[lane0])
    traffic, lights, app = setup(small_town, 1, lane1, [2.0], 8.0)
    traffic.route[0] = [lane1, connector, small_town.lanes[connector].successors[0]]
    reached = False
    for _ in range(100):
        force_light(lights, app, green=False)
        traffic.step(0.1, lights, NO_CROSSERS, far_ego(small_town))
        reached |= traffic.route[0, 0] == lane0 and traffic.prev_lane[0] < 0
    assert reached and traffic.route[0, 1] == connector


def test_no_two_vehicles_overlap_in_a_busy_town():
    town = build_town(town_spec("town05"))
    traffic = BackgroundTraffic(town, TrafficSpec(vehicles=50), np.random.default_rng(4), 50)
    lights = TrafficLights(
        town.spec,
        np.array([a.intersection for a in town.approaches]),
        np.array([a.arm for a in town.approaches]),
        np.random.default_rng(4),
    )
    for k in range(600):
        lights.update(0.1 * k)
        traffic.step(0.1, lights, NO_CROSSERS, far_ego(town))
        lane, s = traffic.lane, traffic.s
        same = (lane[:, None] == lane[None, :]) & ~np.eye(len(lane), dtype=bool)
        ahead = s[None, :] - s[:, None]
        bumper = ahead - traffic.length[0]
        assert not np.any(same & (ahead >= 0) & (bumper < 0.0)), "two vehicles overlap on a lane"
    assert traffic.speed.mean() > 1.0  # and the town is not gridlocked
