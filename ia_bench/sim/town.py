"""Towns: a spec turned into a highway-env ``RoadNetwork`` plus the urban geometry it lacks.

Layout of an intersection ``I`` with arm ``a`` (0 east, 1 north, 2 west, 3 south; ``u_a`` its
unit vector) and half-size ``h = lanes * lane_width + corner_margin``::

    road lanes   from the box edge of one intersection to the box edge of the next; lane
                 k = 0 is next to the centre line, k = lanes-1 at the kerb (right-hand traffic)
    connectors   inside the box: straight from every lane, left turns from lane 0 into
                 lane 0, right turns from the kerb lane into the kerb lane (quarter circles);
                 where that leaves a lane with no way out (a corner), every manoeuvre k -> k
    crosswalk    the first ``crosswalk_width`` metres of each arm outside the box
    stop line    1 m before the crosswalk, on the incoming lanes
    lights       EU: at the stop line on the right kerb; US: over the exit lanes on the far side
    sidewalks    strips along both kerbs; quarter discs at the box corners; a band along the
                 side of a missing arm

highway-env's node names: ``"{I}.{arm}i"`` where lanes enter intersection I from arm ``arm``
and ``"{I}.{arm}o"`` where they leave it. The highway loop (``hw+``/``hw-``) has no junction.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from enum import IntEnum
from functools import cached_property

import numpy as np
from highway_env.road.lane import CircularLane, LineType, StraightLane
from highway_env.road.road import RoadNetwork

from ia_bench.config import ConfigError
from ia_bench.sim.lanes import LaneTable
from ia_bench.sim.spec import TownSpec
from ia_bench.sim.surface import SurfaceMap
from ia_bench.vocab import Manoeuvre

ARM_NAMES = "ENWS"
ARM_UNIT = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
GRID_STEP = {0: (0, 1), 1: (1, 0), 2: (0, -1), 3: (-1, 0)}  # arm -> (d_row, d_col)


def left_normal(u: np.ndarray) -> np.ndarray:
    return np.array([-u[1], u[0]])


def exit_arm(entry_arm: int, manoeuvre: Manoeuvre) -> int:
    """The arm a vehicle entering from ``entry_arm`` leaves by (right-hand traffic)."""
    return (entry_arm + {Manoeuvre.STRAIGHT: 2, Manoeuvre.LEFT: 3, Manoeuvre.RIGHT: 1}[manoeuvre]) % 4


class LaneKind(IntEnum):
    ROAD = 0
    CONNECTOR = 1
    HIGHWAY = 2


class WalkKind(IntEnum):
    SIDEWALK = 0
    CORNER = 1
    CROSSWALK = 2


@dataclass
class LaneInfo:
    """Topology of one lane; geometry lives in ``Town.table`` and ``Town.hw_lanes``."""

    index: int
    key: tuple[str, str, int]  # highway-env lane index (from, to, id)
    kind: LaneKind
    number: int  # 0 next to the centre line, lanes-1 at the kerb
    successors: list[int] = field(default_factory=list)
    left: int = -1  # neighbour lane towards the centre line (same direction), or -1
    right: int = -1
    approach: int = -1  # road lane: the approach it feeds; connector: the approach it leaves
    intersection: int = -1  # road lane: the one it enters; connector: the one it crosses
    manoeuvre: Manoeuvre | None = None  # connectors only
    stop_s: float = np.inf  # road lanes entering an intersection: the stop line's s


@dataclass
class Approach:
    """One arm's incoming road into one intersection, with its light."""

    index: int
    intersection: int
    arm: int
    lanes: list[int]  # incoming road lanes, by number
    stop_s: float
    light_xy: np.ndarray
    light_heading: float  # the direction the light faces (towards its drivers)
    connectors: dict[Manoeuvre, list[int]] = field(default_factory=dict)


@dataclass
class Intersection:
    index: int
    name: str
    row: int
    col: int
    center: np.ndarray
    approaches: dict[int, int] = field(default_factory=dict)  # arm -> approach index


@dataclass
class WalkGraph:
    """Where pedestrians walk: nodes on sidewalks, edges along kerbs, corners, crosswalks."""

    nodes: np.ndarray  # (n, 2)
    edges: list[tuple[int, int, WalkKind, int]]  # (a, b, kind, approach for crosswalks or -1)
    twin: dict[int, int]  # sidewalk edge -> the sidewalk edge across the road, same direction

    @cached_property
    def adjacency(self) -> list[list[int]]:
        adj: list[list[int]] = [[] for _ in range(len(self.nodes))]
        for e, (a, b, _, _) in enumerate(self.edges):
            adj[a].append(e)
            adj[b].append(e)
        return adj


class Town:
    """A built town. Construct with :func:`build_town`."""

    def __init__(self, spec: TownSpec):
        self.spec = spec
        self.network = RoadNetwork()
        self.lanes: list[LaneInfo] = []
        self.hw_lanes: list = []  # highway-env lane objects, by global index
        self.approaches: list[Approach] = []
        self.intersections: list[Intersection] = []
        self.road_polygons: list[np.ndarray] = []  # drivable surface, one polygon each
        self.sidewalk_polygons: list[np.ndarray] = []
        self.crosswalk_polygons: list[np.ndarray] = []
        self.stop_lines: list[np.ndarray] = []  # (2, 2) segments
        self.walk: WalkGraph | None = None
        self.table: LaneTable | None = None
        self.topology: TopologyArrays | None = None
        self._key_to_index: dict[tuple[str, str, int], int] = {}

    @cached_property
    def surface(self) -> SurfaceMap:
        """Raster of the ground (road, sidewalk, off) for O(1) point tests."""
        return SurfaceMap(self.road_polygons, self.sidewalk_polygons)

    # -- lookups -------------------------------------------------------------------
    @property
    def half_size(self) -> float:
        return self.spec.lanes_per_direction * self.spec.lane_width + self.spec.corner_margin

    def lane_index(self, key: tuple[str, str, int]) -> int:
        return self._key_to_index[key]

    def intersection_named(self, name: str) -> Intersection:
        for inter in self.intersections:
            if inter.name == name:
                return inter
        names = [i.name for i in self.intersections]
        raise ConfigError(f"town {self.spec.name}: no intersection {name!r}; it has {names}")

    def road_lanes(self) -> np.ndarray:
        """Indices of lanes where vehicles may spawn (roads and highway, no connectors)."""
        return np.array([lane.index for lane in self.lanes if lane.kind != LaneKind.CONNECTOR])

    @cached_property
    def lane_predecessor(self) -> dict[int, int]:
        """Connector -> the road lane it departs from."""
        pred = {}
        for info in self.lanes:
            for nxt in info.successors:
                if self.lanes[nxt].kind == LaneKind.CONNECTOR:
                    pred[nxt] = info.index
        return pred

    # -- construction ----------------------------------------------------------------
    def _add_lane(self, lane, frm: str, to: str, kind: LaneKind, number: int, **info) -> int:
        key = (frm, to, len(self.network.graph.get(frm, {}).get(to, [])))
        self.network.add_lane(frm, to, lane)
        index = len(self.lanes)
        self.lanes.append(LaneInfo(index=index, key=key, kind=kind, number=number, **info))
        self.hw_lanes.append(lane)
        self._key_to_index[key] = index
        return index


def _grid_coordinates(spec: TownSpec) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(spec.layout_seed)

    def axis(n):
        gaps = spec.block_length + rng.uniform(-spec.block_jitter, spec.block_jitter, n - 1)
        return np.concatenate([[0.0], np.cumsum(gaps)])

    return axis(spec.cols), axis(spec.rows)  # x per column, y per row


def _links(spec: TownSpec) -> set[tuple[tuple[int, int], int]]:
    """Undirected links as (node, arm) with arm in {0 east, 1 north}."""
    removed = {frozenset(link) for link in spec.removed_links}
    links = set()
    for r in range(spec.rows):
        for c in range(spec.cols):
            for arm in (0, 1):
                dr, dc = GRID_STEP[arm]
                r2, c2 = r + dr, c + dc
                if r2 < spec.rows and c2 < spec.cols and frozenset({(r, c), (r2, c2)}) not in removed:
                    links.add(((r, c), arm))
    return links


def _check_connected(spec: TownSpec, arms: dict[tuple[int, int], set[int]]) -> None:
    for node, node_arms in arms.items():
        if len(node_arms) < 2:
            raise ConfigError(
                f"town {spec.name}.removed_links: intersection r{node[0]}c{node[1]} keeps {len(node_arms)} road(s); "
                "every intersection needs >= 2"
            )
    start = next(iter(arms))
    seen, todo = {start}, [start]
    while todo:
        r, c = todo.pop()
        for arm in arms[(r, c)]:
            dr, dc = GRID_STEP[arm]
            if (r + dr, c + dc) not in seen:
                seen.add((r + dr, c + dc))
                todo.append((r + dr, c + dc))
    if len(seen) != len(arms):
        raise ConfigError(f"town {spec.name}.removed_links: the grid falls apart into disconnected pieces")


def _rect(center: np.ndarray, u: np.ndarray, x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    """Polygon of the rectangle [x0, x1] x [y0, y1] in the frame (center, u, left(u))."""
    n = left_normal(u)
    corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    return np.array([center + x * u + y * n for x, y in corners])


def build_town(spec: TownSpec) -> Town:
    """Build the road network, lights, sidewalks and walking graph of ``spec``."""
    spec.validate()
    town = Town(spec)
    xs, ys = _grid_coordinates(spec)
    arms: dict[tuple[int, int], set[int]] = {(r, c): set() for r in range(spec.rows) for c in range(spec.cols)}
    for (r, c), arm in _links(spec):
        dr, dc = GRID_STEP[arm]
        arms[(r, c)].add(arm)
        arms[(r + dr, c + dc)].add(arm + 2)
    _check_connected(spec, arms)
    for r in range(spec.rows):
        for c in range(spec.cols):
            town.intersections.append(
                Intersection(len(town.intersections), f"r{r}c{c}", r, c, np.array([xs[c], ys[r]]))
            )
    incoming, outgoing = _add_roads(town)
    for inter in town.intersections:
        present = arms[(inter.row, inter.col)]
        _add_approaches(town, inter, present, incoming)
        _add_connectors(town, inter, present, outgoing)
        _add_intersection_sidewalks(town, inter, present)
    if spec.highway_loop:
        _add_highway_loop(town, xs, ys)
    town.walk = _walk_graph(town, arms)
    town.table = LaneTable(town.hw_lanes)
    town.topology = TopologyArrays.of(town)
    return town


def _add_roads(town: Town) -> tuple[dict, dict]:
    """Road lanes, both directions of every link; returns the lanes entering and leaving
    each (intersection, arm)."""
    spec = town.spec
    w, n_lanes, h = spec.lane_width, spec.lanes_per_direction, town.half_size
    road_half = n_lanes * w
    by_rc = {(i.row, i.col): i for i in town.intersections}
    incoming: dict[tuple[int, int], list[int]] = {}
    outgoing: dict[tuple[int, int], list[int]] = {}
    for (r, c), arm in sorted(_links(spec)):
        dr, dc = GRID_STEP[arm]
        for a_rc, b_rc, out_arm in (((r, c), (r + dr, c + dc), arm), ((r + dr, c + dc), (r, c), arm + 2)):
            a, b = by_rc[a_rc], by_rc[b_rc]
            u, nrm = ARM_UNIT[out_arm], left_normal(ARM_UNIT[out_arm])
            in_arm = (out_arm + 2) % 4
            frm, to = f"{a.name}.{ARM_NAMES[out_arm]}o", f"{b.name}.{ARM_NAMES[in_arm]}i"
            for k in range(n_lanes):
                offset = -(k + 0.5) * w
                lane = StraightLane(
                    a.center + u * h + nrm * offset,
                    b.center - u * h + nrm * offset,
                    width=w,
                    line_types=(
                        LineType.CONTINUOUS if k == n_lanes - 1 else LineType.STRIPED,
                        LineType.CONTINUOUS_LINE if k == 0 else LineType.STRIPED,
                    ),
                )
                stop_s = lane.length - spec.crosswalk_width - 1.0
                idx = town._add_lane(lane, frm, to, LaneKind.ROAD, k, intersection=b.index, stop_s=stop_s)
                incoming.setdefault((b.index, in_arm), []).append(idx)
                outgoing.setdefault((a.index, out_arm), []).append(idx)
            road_len = np.linalg.norm(b.center - a.center) - 2 * h
            town.road_polygons.append(_rect(a.center, u, h, h + road_len, -road_half, 0.0))
            # Kerb-side sidewalk of this direction (the other direction adds the other side).
            town.sidewalk_polygons.append(
                _rect(a.center, u, h, h + road_len, -road_half - spec.sidewalk_width, -road_half)
            )
    for lanes in incoming.values():
        for k, idx in enumerate(lanes):
            town.lanes[idx].left = lanes[k - 1] if k > 0 else -1
            town.lanes[idx].right = lanes[k + 1] if k + 1 < len(lanes) else -1
    return incoming, outgoing


def _add_approaches(town: Town, inter: Intersection, present: set[int], incoming: dict) -> None:
    """One approach per arm: its light (EU near side, US far side), stop line, crosswalk."""
    spec, h = town.spec, town.half_size
    road_half = spec.lanes_per_direction * spec.lane_width
    center = inter.center
    town.road_polygons.append(_rect(center, ARM_UNIT[0], -h, h, -h, h))
    for arm in sorted(present):
        u, nrm = ARM_UNIT[arm], left_normal(ARM_UNIT[arm])
        lanes = incoming[(inter.index, arm)]
        if spec.light_placement == "eu":
            light = center + u * (h + spec.crosswalk_width + 1.0) + nrm * (road_half + 0.5 * spec.sidewalk_width)
        else:
            light = center - u * (h + 1.0) + nrm * (0.5 * road_half)
        app = Approach(
            len(town.approaches),
            inter.index,
            arm,
            lanes,
            town.lanes[lanes[0]].stop_s,
            light,
            float(np.arctan2(u[1], u[0])),
        )
        town.approaches.append(app)
        inter.approaches[arm] = app.index
        for idx in lanes:
            town.lanes[idx].approach = app.index
        town.crosswalk_polygons.append(_rect(center, u, h, h + spec.crosswalk_width, -road_half, road_half))
        line_x = h + spec.crosswalk_width + 1.0
        town.stop_lines.append(np.array([center + u * line_x, center + u * line_x + nrm * road_half]))


def _add_connectors(town: Town, inter: Intersection, present: set[int], outgoing: dict) -> None:
    """Connectors k -> k: straight from every lane, left from lane 0, right from the kerb
    lane; a lane that no manoeuvre would leave from (at a corner) gets all of them."""
    n_lanes, w = town.spec.lanes_per_direction, town.spec.lane_width
    for arm in sorted(present):
        app = town.approaches[inter.approaches[arm]]
        possible = [m for m in Manoeuvre if exit_arm(arm, m) in present]
        lanes_for = {Manoeuvre.STRAIGHT: range(n_lanes), Manoeuvre.LEFT: [0], Manoeuvre.RIGHT: [n_lanes - 1]}
        for k in range(n_lanes):
            if not any(k in lanes_for[m] for m in possible):
                lanes_for = {m: sorted({*lanes_for[m], k}) for m in lanes_for}
        for manoeuvre in possible:
            out = exit_arm(arm, manoeuvre)
            for k in lanes_for[manoeuvre]:
                src, dst = app.lanes[k], outgoing[(inter.index, out)][k]
                lane = _connector(
                    town.hw_lanes[src].end, town.hw_lanes[src].heading, town.hw_lanes[dst].start, manoeuvre, w
                )
                idx = town._add_lane(
                    lane,
                    f"{inter.name}.{ARM_NAMES[arm]}i",
                    f"{inter.name}.{ARM_NAMES[out]}o",
                    LaneKind.CONNECTOR,
                    k,
                    approach=app.index,
                    intersection=inter.index,
                    manoeuvre=manoeuvre,
                    successors=[dst],
                )
                town.lanes[src].successors.append(idx)
                app.connectors.setdefault(manoeuvre, []).append(idx)


def _add_intersection_sidewalks(town: Town, inter: Intersection, present: set[int]) -> None:
    """Quarter discs at the box corners (clear of the turning lanes), bands along missing arms."""
    spec, h = town.spec, town.half_size
    road_half = spec.lanes_per_direction * spec.lane_width
    rho = h - road_half
    for arm in range(4):
        diagonal = ARM_UNIT[arm] + ARM_UNIT[(arm + 1) % 4]
        corner = inter.center + h * diagonal
        start = np.arctan2(-diagonal[1], -diagonal[0]) - np.pi / 4
        angles = np.linspace(start, start + np.pi / 2, 7)
        town.sidewalk_polygons.append(np.vstack([corner, corner + rho * np.stack([np.cos(angles), np.sin(angles)], 1)]))
        if arm not in present:
            reach = h + spec.sidewalk_width
            town.sidewalk_polygons.append(_rect(inter.center, ARM_UNIT[arm], road_half, reach, -reach, reach))


@dataclass
class TopologyArrays:
    """Per-lane and per-approach facts as arrays, for the vectorised traffic."""

    kind: np.ndarray  # LaneKind per lane
    number: np.ndarray
    left: np.ndarray  # -1: none
    right: np.ndarray
    successor: np.ndarray  # the unique next lane of connectors and highway lanes; -1 for roads
    stop_approach: np.ndarray  # road lanes: the approach whose stop line they carry; else -1
    stop_s: np.ndarray
    departs_from: np.ndarray  # connectors: the road lane they leave from; else -1
    connector_approach: np.ndarray  # connectors: the approach they leave; else -1
    approach_intersection: np.ndarray  # (A,) the intersection of each approach
    siblings: (
        np.ndarray
    )  # (lanes, S) connectors: the others that leave the same road lane (they overlap at first); -1 padded

    @classmethod
    def of(cls, town: Town) -> TopologyArrays:
        lanes = town.lanes

        def arr(f, dtype=int):
            return np.array([f(lane) for lane in lanes], dtype=dtype)

        is_conn = arr(lambda lane: lane.kind == LaneKind.CONNECTOR, bool)
        inter = np.array([a.intersection for a in town.approaches])
        departs_from = np.array([town.lane_predecessor.get(lane.index, -1) for lane in lanes])
        leaving = {d: np.flatnonzero(is_conn & (departs_from == d)) for d in set(departs_from[is_conn].tolist())}
        width = max(1, max((len(c) for c in leaving.values()), default=1) - 1)
        siblings = np.full((len(lanes), width), -1)
        for connectors in leaving.values():
            for c in connectors:
                others = connectors[connectors != c]
                siblings[c, : len(others)] = others
        return cls(
            kind=arr(lambda lane: int(lane.kind)),
            number=arr(lambda lane: lane.number),
            left=arr(lambda lane: lane.left),
            right=arr(lambda lane: lane.right),
            successor=arr(lambda lane: lane.successors[0] if lane.kind != LaneKind.ROAD else -1),
            stop_approach=arr(lambda lane: lane.approach if lane.kind == LaneKind.ROAD else -1),
            stop_s=arr(lambda lane: lane.stop_s if lane.kind == LaneKind.ROAD else np.inf, float),
            departs_from=departs_from,
            connector_approach=np.where(is_conn, arr(lambda lane: lane.approach), -1),
            approach_intersection=inter,
            siblings=siblings,
        )


def _connector(p: np.ndarray, heading: float, q: np.ndarray, manoeuvre: Manoeuvre, width: float):
    """The lane from ``p`` (heading ``heading``) to ``q``: a segment or a quarter circle."""
    if manoeuvre == Manoeuvre.STRAIGHT:
        return StraightLane(p, q, width=width, line_types=(LineType.NONE, LineType.NONE))
    d = np.array([np.cos(heading), np.sin(heading)])
    radius = float(np.dot(q - p, d))
    side = 1.0 if manoeuvre == Manoeuvre.LEFT else -1.0
    center = p + side * left_normal(d) * radius
    assert abs(abs(np.dot(q - p, left_normal(d))) - radius) < 1e-6, "connector is not a quarter circle"
    phase = float(np.arctan2(*(p - center)[::-1]))
    return CircularLane(
        center,
        radius,
        phase,
        phase + side * np.pi / 2,
        clockwise=side > 0,
        width=width,
        line_types=(LineType.NONE, LineType.NONE),
    )


def _add_highway_loop(town: Town, xs: np.ndarray, ys: np.ndarray) -> None:
    """A two-way multi-lane ring road around the grid, with no junction: four sides joined
    by quarter circles; ``hw+`` runs counter-clockwise on the outside of the median, ``hw-``
    clockwise on the inside (right-hand traffic)."""
    spec = town.spec
    w, n, rc = spec.lane_width, spec.highway_lanes, spec.highway_corner_radius
    margin = spec.highway_margin + town.half_size + n * w
    x0, x1, y0, y1 = xs[0] - margin, xs[-1] + margin, ys[0] - margin, ys[-1] + margin
    corners = [np.array(p) for p in ((x1 - rc, y0 + rc), (x1 - rc, y1 - rc), (x0 + rc, y1 - rc), (x0 + rc, y0 + rc))]
    outward = ARM_UNIT[[3, 0, 1, 2]]  # outward normal of the bottom, right, top, left sides
    lines = (LineType.CONTINUOUS, LineType.CONTINUOUS_LINE)

    def line_types(k):
        return (lines[0] if k == n - 1 else LineType.STRIPED, lines[1] if k == 0 else LineType.STRIPED)

    for direction, tag in ((1, "hw+"), (-1, "hw-")):
        pieces = []  # per piece, a function lane number -> highway-env lane
        for j in range(4):
            i = j if direction > 0 else (-j) % 4
            a, b = (corners[i - 1], corners[i]) if direction > 0 else (corners[i], corners[i - 1])
            o = outward[i]
            u = (b - a) / np.linalg.norm(b - a)
            arc_centre = b
            phase = float(np.arctan2(o[1], o[0]))

            def side(k, a=a, b=b, o=o, u=u):
                offset = left_normal(u) * (-(k + 0.5) * w)
                return StraightLane(a + rc * o + offset, b + rc * o + offset, width=w, line_types=line_types(k))

            def arc(k, c=arc_centre, phase=phase, direction=direction):
                radius = rc + direction * (k + 0.5) * w
                return CircularLane(
                    c,
                    radius,
                    phase,
                    phase + direction * np.pi / 2,
                    clockwise=direction > 0,
                    width=w,
                    line_types=line_types(k),
                )

            pieces += [side, arc]
        ids = [
            [
                town._add_lane(make(k), f"{tag}.{p}", f"{tag}.{(p + 1) % len(pieces)}", LaneKind.HIGHWAY, k)
                for k in range(n)
            ]
            for p, make in enumerate(pieces)
        ]
        for p, lanes in enumerate(ids):
            for k, idx in enumerate(lanes):
                info = town.lanes[idx]
                info.successors = [ids[(p + 1) % len(ids)][k]]
                info.left = lanes[k - 1] if k > 0 else -1
                info.right = lanes[k + 1] if k + 1 < n else -1
                town.road_polygons.append(_lane_polygon(town.hw_lanes[idx], -0.5 * w, 0.5 * w))
                if k == n - 1:
                    town.sidewalk_polygons.append(
                        _lane_polygon(town.hw_lanes[idx], -0.5 * w - spec.sidewalk_width, -0.5 * w)
                    )


def _lane_polygon(lane, r0: float, r1: float, step: float = 2.0) -> np.ndarray:
    s = np.linspace(0.0, lane.length, max(2, int(np.ceil(lane.length / step)) + 1))
    left = [lane.position(si, r1) for si in s]
    right = [lane.position(si, r0) for si in s[::-1]]
    return np.array(left + right)


def _walk_graph(town: Town, arms: dict[tuple[int, int], set[int]]) -> WalkGraph:
    """Nodes at each arm's two kerbs by the crosswalk; edges along the kerbs between
    intersections, around box corners (through the outer corners of missing arms), and
    across crosswalks (tagged with the approach whose stopped traffic they cross)."""
    spec = town.spec
    h, road_half = town.half_size, spec.lanes_per_direction * spec.lane_width
    lateral = road_half + 0.5 * spec.sidewalk_width
    along = h + 0.5 * spec.crosswalk_width
    nodes: list[np.ndarray] = []
    edges: list[tuple[int, int, WalkKind, int]] = []
    node_of: dict[tuple[int, int, int], int] = {}  # (intersection, arm, side) -> node

    def add(p):
        nodes.append(p)
        return len(nodes) - 1

    for inter in town.intersections:
        present = sorted(arms[(inter.row, inter.col)])
        for arm in present:
            u, nrm = ARM_UNIT[arm], left_normal(ARM_UNIT[arm])
            for side in (1, -1):
                node_of[(inter.index, arm, side)] = add(inter.center + u * along + nrm * side * lateral)
            edges.append(
                (
                    node_of[(inter.index, arm, 1)],
                    node_of[(inter.index, arm, -1)],
                    WalkKind.CROSSWALK,
                    inter.approaches[arm],
                )
            )
        for i, arm in enumerate(present):
            nxt = present[(i + 1) % len(present)]
            gap = (nxt - arm) % 4 or 4
            chain = [node_of[(inter.index, arm, 1)]]
            for step in range(gap if gap > 1 else 0):  # around the outer box corners of missing arms
                a = (arm + step) % 4
                chain.append(
                    add(
                        inter.center
                        + (town.half_size + 0.5 * spec.sidewalk_width) * (ARM_UNIT[a] + ARM_UNIT[(a + 1) % 4])
                    )
                )
            chain.append(node_of[(inter.index, nxt, -1)])
            edges.extend((p, q, WalkKind.CORNER, -1) for p, q in itertools.pairwise(chain))
    by_rc = {(i.row, i.col): i for i in town.intersections}
    twin = {}
    for (r, c), arm in sorted(_links(spec)):
        dr, dc = GRID_STEP[arm]
        a, b = by_rc[(r, c)], by_rc[(r + dr, c + dc)]
        first = len(edges)
        for side in (1, -1):
            edges.append((node_of[(a.index, arm, side)], node_of[(b.index, arm + 2, -side)], WalkKind.SIDEWALK, -1))
        twin[first], twin[first + 1] = first + 1, first
    return WalkGraph(np.array(nodes), edges, twin)
