"""Town geometry: lane continuity, the lane table against highway-env, connectors, lights,
sidewalks, the walking graph, the surface raster, and bad specs."""

from __future__ import annotations

import numpy as np
import pytest
from highway_env.road.road import RoadNetwork

from ia_bench.config import ConfigError, preset
from ia_bench.sim.spec import TownSpec, town_spec
from ia_bench.sim.surface import Ground
from ia_bench.sim.town import LaneKind, WalkKind, build_town
from ia_bench.vocab import Manoeuvre

PRESETS = ["town01", "town02", "town04", "town05", "unseen_eu", "unseen_us"]


@pytest.mark.parametrize("name", PRESETS)
def test_every_lane_continues_into_its_successors(name):
    town = build_town(town_spec(name))
    assert isinstance(town.network, RoadNetwork)
    table = town.table
    for lane in town.lanes:
        assert lane.successors, f"lane {lane.key} is a dead end"
        end, end_heading = table.pose(np.array(lane.index), np.array(table.length[lane.index]))
        for nxt in lane.successors:
            start, start_heading = table.pose(np.array(nxt), np.array(0.0))
            assert np.linalg.norm(end - start) < 1e-6
            assert abs(np.angle(np.exp(1j * (end_heading - start_heading)))) < 1e-6


def test_lane_table_matches_highway_env_lanes(small_town):
    rng = np.random.default_rng(0)
    for lane in small_town.lanes:
        hw = small_town.hw_lanes[lane.index]
        s, r = rng.uniform(0, hw.length), rng.uniform(-1.5, 1.5)
        xy, heading = small_town.table.pose(np.array(lane.index), np.array(s), r)
        assert np.allclose(xy, hw.position(s, r))
        assert abs(np.angle(np.exp(1j * (heading - hw.heading_at(s))))) < 1e-9
        s2, r2 = small_town.table.local(np.array(lane.index), hw.position(s, r))
        assert np.isclose(s2, s) and np.isclose(r2, r)


def test_connectors_leave_from_the_lanes_right_hand_traffic_uses(small_town):
    """Left turns from the lane by the centre line, right turns from the kerb lane, straight
    from both; an approach with a single way out (a corner) has it from both lanes."""
    topo = small_town.topology
    for app in small_town.approaches:
        numbers = {m: sorted(int(topo.number[topo.departs_from[c]]) for c in cs) for m, cs in app.connectors.items()}
        if len(numbers) == 1:
            assert list(numbers.values()) == [[0, 1]]
        else:
            assert numbers.get(Manoeuvre.LEFT, [0]) == [0]
            assert numbers.get(Manoeuvre.RIGHT, [1]) == [1]
            assert numbers.get(Manoeuvre.STRAIGHT, [0, 1]) == [0, 1]


def test_light_placement_eu_near_side_us_far_side(small_town, cross_town):
    for town, sign in ((cross_town, 1.0), (small_town, -1.0)):
        for app in town.approaches:
            centre = town.intersections[app.intersection].center
            u = np.array([np.cos(app.light_heading), np.sin(app.light_heading)])  # from the box towards the drivers
            along = float(np.dot(app.light_xy - centre, u))
            assert sign * along > town.half_size  # EU: before the box, on the drivers' side; US: beyond it


def test_walk_graph_crosswalks_and_twins(cross_town):
    graph = cross_town.walk
    crosswalks = [e for e in graph.edges if e[2] == WalkKind.CROSSWALK]
    assert len(crosswalks) == len(cross_town.approaches)
    assert {e[3] for e in crosswalks} == set(range(len(cross_town.approaches)))
    for e, twin in graph.twin.items():
        assert graph.twin[twin] == e and graph.edges[e][2] == graph.edges[twin][2] == WalkKind.SIDEWALK
    assert all(len(adj) >= 2 for adj in graph.adjacency)  # nobody is trapped at a dead end


def test_surface_raster(cross_town):
    surface = cross_town.surface
    lanes = cross_town.road_lanes()
    xy, _ = cross_town.table.pose(lanes, cross_town.table.length[lanes] / 2)
    assert np.all(surface.at(xy) == Ground.ROAD)
    assert np.all(surface.at(cross_town.walk.nodes) == Ground.SIDEWALK)
    a, b = cross_town.intersections[0].center, cross_town.intersections[4].center
    assert surface.at((a + b) / 2) == Ground.OFF  # the middle of a block is a building


def test_highway_loop_has_no_junctions():
    town = build_town(town_spec("town04"))
    highway = [lane for lane in town.lanes if lane.kind == LaneKind.HIGHWAY]
    assert len(highway) == 2 * 8 * town.spec.highway_lanes  # two directions, 4 sides + 4 arcs
    assert all(
        len(lane.successors) == 1 and town.lanes[lane.successors[0]].kind == LaneKind.HIGHWAY for lane in highway
    )


@pytest.mark.parametrize(
    "change, message",
    [
        ({"rows": 1}, "rows/cols"),
        ({"lanes_per_direction": 3}, "lanes_per_direction"),
        ({"light_placement": "uk"}, "light_placement"),
        ({"block_length": 40.0}, "block_length"),
        ({"removed_links": [[[0, 0], [1, 1]]]}, "not grid neighbours"),
        ({"removed_links": [[[0, 0], [0, 1]], [[0, 0], [1, 0]]]}, "removed_links"),
        ({"colour": "red"}, "unknown field"),
    ],
)
def test_bad_town_specs_name_the_field(change, message):
    data = {**preset("town", "town02"), **change}
    with pytest.raises(ConfigError, match=message):
        build_town(TownSpec.from_dict(data))


def test_unknown_preset_lists_the_known_ones():
    with pytest.raises(ConfigError, match="town05"):
        town_spec("atlantis")
