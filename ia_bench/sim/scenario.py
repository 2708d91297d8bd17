"""Scenarios: a fixed start and a list of intersection orders (the paper's test protocol).

``start`` names a road by the intersection it leaves and the arm it leaves by
(``"r0c1:E"``), or a piece of the highway loop (``"hw+:0"``, ``"hw-:3"``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ia_bench.config import ConfigError
from ia_bench.sim.route import Route
from ia_bench.sim.town import ARM_NAMES, LaneKind, Town
from ia_bench.vocab import Manoeuvre


@dataclass(frozen=True)
class Scenario:
    start: str
    lane: int = 0
    s: float = 10.0
    orders: tuple[Manoeuvre, ...] = ()

    @classmethod
    def from_dict(cls, data: dict, where: str = "scenario") -> Scenario:
        unknown = sorted(set(data) - {"start", "lane", "s", "orders"})
        if unknown:
            raise ConfigError(f"{where}: unknown field(s) {unknown}; known: ['lane', 'orders', 's', 'start']")
        if "start" not in data:
            raise ConfigError(f"{where}.start: missing (e.g. 'r0c0:E')")
        try:
            orders = tuple(Manoeuvre.parse(o) for o in data.get("orders", ()))
        except ValueError as err:
            raise ConfigError(f"{where}.orders: {err}") from None
        return cls(str(data["start"]), int(data.get("lane", 0)), float(data.get("s", 10.0)), orders)

    def to_dict(self) -> dict:
        return {"start": self.start, "lane": self.lane, "s": self.s, "orders": [o.name.lower() for o in self.orders]}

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
        """Plan the whole route once: raises a ConfigError for an impossible order. A start on
        the highway loop meets no intersection (the loop only leads to itself): nothing to plan
        (planned, its endless route took a minute), and no order it could ever take."""
        lane, s = self.start_lane(town)
        if town.lanes[lane].kind == LaneKind.HIGHWAY:
            if self.orders:
                raise ConfigError(
                    f"scenario.orders: {self.start!r} is on the highway loop, which meets no intersection; "
                    "give it no orders"
                )
            return
        route = Route(town, np.random.default_rng(0), lane, s, list(self.orders), horizon=10**6)
        assert route.complete_planning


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
