"""Routes and commands: legs follow the network, manoeuvres follow the orders, commands
come before the manoeuvres, lane changes ramp smoothly; impossible orders are refused."""

from __future__ import annotations

import numpy as np
import pytest

from ia_bench.config import ConfigError
from ia_bench.sim.route import Route, RouteError
from ia_bench.sim.scenario import Scenario, scenario_suite
from ia_bench.sim.spec import town_spec
from ia_bench.sim.town import LaneKind, build_town
from ia_bench.vocab import Command, Manoeuvre


def start_lane(town, start="r1c0:E", lane=0):
    return Scenario(start, lane).start_lane(town)[0]


def test_legs_connect_and_follow_the_orders(cross_town):
    orders = [Manoeuvre.STRAIGHT, Manoeuvre.LEFT, Manoeuvre.LEFT, Manoeuvre.LEFT]
    route = Route(cross_town, np.random.default_rng(0), start_lane(cross_town), 5.0, orders, horizon=100)
    assert route.complete_planning
    assert [leg.manoeuvre for leg in route.legs if leg.manoeuvre is not None] == orders
    for a, b in zip(route.legs, route.legs[1:]):
        if b.second_half:
            assert cross_town.lanes[b.lane].key[:2] == cross_town.lanes[a.lane].key[:2]  # same road
        else:
            assert b.lane in cross_town.lanes[a.lane].successors


def test_commands_announce_the_manoeuvre(cross_town):
    route = Route(cross_town, np.random.default_rng(0), start_lane(cross_town), 5.0, [Manoeuvre.LEFT], horizon=10)
    road_length = cross_town.table.length[route.leg.lane]
    assert route.command(5.0, 30.0) == Command.FOLLOW_LANE
    assert route.command(road_length - 29.0, 30.0) == Command.LEFT
    route.advance()
    assert route.leg.manoeuvre == Manoeuvre.LEFT and route.command(1.0, 30.0) == Command.LEFT
    route.advance()
    assert route.command(1.0, 30.0) == Command.FOLLOW_LANE


def test_lane_change_commands_and_a_continuous_reference(small_town):
    topo = small_town.topology
    # Start in the kerb lane of a road whose next intersection needs a left turn (from lane 0).
    for app in small_town.approaches:
        if Manoeuvre.LEFT in app.connectors and len(app.connectors) > 1:
            lane = app.lanes[1]
            break
    route = Route(small_town, np.random.default_rng(0), lane, 2.0, [Manoeuvre.LEFT], horizon=10)
    first, second = route.legs[0], route.legs[1]
    assert first.change is not None and second.second_half and second.lane == topo.left[lane]
    s1, s2, delta = first.change
    assert delta == pytest.approx(small_town.spec.lane_width)  # towards the centre line: left
    assert route.command(s1 + 1.0, 30.0) == Command.CHANGE_LANE_LEFT
    mid = first.s_end
    a = small_town.hw_lanes[first.lane].position(mid, float(first.reference(mid)[0]))
    b = small_town.hw_lanes[second.lane].position(mid, float(second.reference(mid)[0]))
    assert np.allclose(a, b)  # the optimal trajectory is continuous across the two legs
    assert first.reference(s1)[0] == 0.0 and second.reference(s2)[0] == 0.0


def test_impossible_order_names_the_order(small_town):
    # r0c0 is a corner: arriving from its east arm, only a right turn (north) exists.
    scenario = Scenario("r0c1:W", 0, 5.0, (Manoeuvre.LEFT,))
    with pytest.raises(RouteError, match=r"orders\[0\]: left is impossible at r0c0"):
        scenario.validate(small_town)


@pytest.mark.parametrize(
    "data, field",
    [
        ({"start": "r9c9:E"}, "no intersection"),
        ({"start": "r0c0:Q"}, "arm"),
        ({"start": "r1c1:E", "lane": 3}, "scenario.lane"),
        ({"start": "r1c1:E", "s": 500.0}, "scenario.s"),
        ({"start": "r1c1:E", "orders": ["backwards"]}, "scenario.orders"),
        ({"begin": "r1c1:E"}, "unknown field"),
    ],
)
def test_bad_scenarios_name_the_field(cross_town, data, field):
    with pytest.raises(ConfigError, match=field):
        Scenario.from_dict(data).validate(cross_town)


def test_suites_are_fixed_by_their_seed(cross_town):
    a, b = scenario_suite(cross_town, 3, seed=7), scenario_suite(cross_town, 3, seed=7)
    assert a == b and len(a[0].orders) == 10
    assert a != scenario_suite(cross_town, 3, seed=8)
    for scenario in a:
        assert cross_town.lanes[scenario.start_lane(cross_town)[0]].kind == LaneKind.ROAD


def test_a_start_on_the_highway_loop_takes_no_orders():
    """The loop leads only to itself: its scenarios validate without planning an endless route,
    and an order there, which no intersection could ever take, is refused."""
    town = build_town(town_spec("town04"))
    Scenario("hw+:0", 0, 10.0).validate(town)
    with pytest.raises(ConfigError, match="'hw\\+:0' is on the highway loop, which meets no intersection"):
        Scenario("hw+:0", 0, 10.0, (Manoeuvre.LEFT,)).validate(town)
