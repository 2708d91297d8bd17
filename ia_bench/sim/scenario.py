"""Scenarios: a fixed start and a list of intersection orders (the paper's test protocol).

``start`` names a road by the intersection it leaves and the arm it leaves by
(``"r0c1:E"``), or a piece of the highway loop (``"hw+:0"``, ``"hw-:3"``). A scenario with a
``goal_s`` is goal-directed (the CARLA benchmark's routes): it ends within ``GOAL_RADIUS_M`` of
the point that far along the road its last order leads to (the start road without orders).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ia_bench.config import ConfigError, identity_fields
from ia_bench.sim.route import Route
from ia_bench.sim.town import ARM_NAMES, LaneKind, Town
from ia_bench.vocab import Manoeuvre

GOAL_RADIUS_M = 5.0  # the CARLA benchmark's success: ending within 5 m of the goal
FIELDS = ("start", "lane", "s", "orders", "goal_s")


@dataclass(frozen=True)
class Scenario:
    start: str
    lane: int = 0
    s: float = 10.0
    orders: tuple[Manoeuvre, ...] = ()
    goal_s: float | None = None  # m along the last road; None: done at the last intersection

    @classmethod
    def from_dict(cls, data: dict, where: str = "scenario") -> Scenario:
        unknown = sorted(set(data) - set(FIELDS))
        if unknown:
            raise ConfigError(f"{where}: unknown field(s) {unknown}; known: {sorted(FIELDS)}")
        if "start" not in data:
            raise ConfigError(f"{where}.start: missing (e.g. 'r0c0:E')")
        try:
            orders = tuple(Manoeuvre.parse(o) for o in data.get("orders", ()))
        except ValueError as err:
            raise ConfigError(f"{where}.orders: {err}") from None
        goal = data.get("goal_s")
        return cls(
            str(data["start"]),
            int(data.get("lane", 0)),
            float(data.get("s", 10.0)),
            orders,
            None if goal is None else float(goal),
        )

    def key(self) -> dict:
        """The scenario as it keys its evaluations: ``goal_s`` (the benchmark's) only where set."""
        return identity_fields(self, ("goal_s",))

    def to_dict(self) -> dict:
        data = {"start": self.start, "lane": self.lane, "s": self.s, "orders": [o.name.lower() for o in self.orders]}
        return data if self.goal_s is None else {**data, "goal_s": self.goal_s}

    def start_lane(self, town: Town) -> tuple[int, float]:
        """The start's lane index and s; ConfigError naming the field if it does not exist."""
        node, _, part = self.start.partition(":")
        if node.startswith("hw"):
            frm = f"{node}.{part}"
        else:
            town.intersection_named(node)
            if part not in ARM_NAMES or len(part) != 1:
                raise ConfigError(f"scenario.start: {self.start!r}: the arm must be one of E, N, W, S")
            frm = f"{node}.{part}o"
        roads = town.network.graph.get(frm)
        if not roads:
            raise ConfigError(f"scenario.start: {self.start!r}: no road leaves there in town {town.spec.name}")
        ((to, lanes),) = roads.items()
        if not 0 <= self.lane < len(lanes):
            raise ConfigError(f"scenario.lane: {self.lane} not in [0, {len(lanes) - 1}] for start {self.start!r}")
        lane = town.lane_index((frm, to, self.lane))
        if not 0 <= self.s < town.table.length[lane]:
            raise ConfigError(f"scenario.s: {self.s} is not on the start road (length {town.table.length[lane]:.1f} m)")
        return lane, self.s

    def validate(self, town: Town) -> None:
        """Plan the whole route once: raises a ConfigError for an impossible order or a goal
        off its last road."""
        self.plan(town)

    def plan(self, town: Town) -> Route | None:
        """The whole route, planned (None on the highway loop: it meets no intersection and only
        leads to itself, so there is nothing to plan, and no order it could ever take)."""
        lane, s = self.start_lane(town)
        if town.lanes[lane].kind == LaneKind.HIGHWAY:
            if self.orders or self.goal_s is not None:
                raise ConfigError(
                    f"scenario: {self.start!r} is on the highway loop, which meets no intersection; "
                    "give it no orders and no goal"
                )
            return None
        route = Route(town, np.random.default_rng(0), lane, s, list(self.orders), horizon=10**6)
        assert route.complete_planning
        if self.goal_s is not None:
            last = route.legs[-1]
            if not last.s_begin + GOAL_RADIUS_M < self.goal_s <= last.s_end:
                raise ConfigError(
                    f"scenario.goal_s: {self.goal_s} m cannot be reached from {self.start!r}: the road its "
                    f"orders end on runs from {last.s_begin:.1f} to {last.s_end:.1f} m"
                )
        return route

    def route_length_m(self, town: Town) -> float:
        """The distance along the route from the start to the goal (a goal-directed scenario)."""
        if self.goal_s is None:
            raise ValueError(f"scenario {self.start!r}: no goal, so no route length")
        legs = self.plan(town).legs
        return sum(leg.s_end - leg.s_begin for leg in legs[:-1]) + self.goal_s - legs[-1].s_begin


def random_scenario(town: Town, rng: np.random.Generator, n_orders: int = 10) -> Scenario:
    """A random urban scenario: a start on a grid road and ``n_orders`` feasible orders."""
    roads = [lane for lane in town.lanes if lane.kind == LaneKind.ROAD]
    for _ in range(100):
        info = roads[rng.integers(len(roads))]
        route = Route(town, rng, info.index, 5.0, horizon=4 * n_orders + 4)
        orders = tuple(leg.manoeuvre for leg in route.legs if leg.manoeuvre is not None)[:n_orders]
        frm = info.key[0]
        node, arm = frm.split(".")
        scenario = Scenario(f"{node}:{arm[0]}", info.number, 5.0, orders)
        try:
            scenario.validate(town)
        except ConfigError:
            continue  # e.g. a lane change the planner placed differently with fewer orders
        return scenario
    raise RuntimeError(f"could not draw a feasible scenario in town {town.spec.name}")


def scenario_suite(town: Town, count: int = 10, seed: int = 0, n_orders: int = 10) -> list[Scenario]:
    """The town's fixed suite: ``count`` scenarios drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    return [random_scenario(town, rng, n_orders) for _ in range(count)]
