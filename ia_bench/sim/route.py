"""The ego's route: legs along lanes, the optimal trajectory, and navigation commands.

A route is planned lazily, a few legs ahead of the ego: one leg per road lane and one per
intersection connector. Where the next manoeuvre leaves from the other lane of a two-lane
road, the road is split into two legs around a lane change, and the optimal trajectory
ramps laterally (a half cosine over ``LANE_CHANGE_M``) from one lane centre to the other.
At intersections the manoeuvre is the next of the scenario's orders, or drawn at random.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from ia_bench.config import ConfigError
from ia_bench.sim.town import ARM_NAMES, LaneKind, Town
from ia_bench.vocab import Command, Manoeuvre

LANE_CHANGE_M = 20.0  # length of a lane change on the optimal trajectory
APPROACH_CLEAR_M = 25.0  # lane changes end this far before the end of the road


class RouteError(ConfigError):
    """The orders cannot be driven in this town (an impossible manoeuvre, a road too short)."""


@dataclass
class Leg:
    lane: int
    s_begin: float
    s_end: float  # the ego moves to the next leg when its s on this lane passes s_end
    change: tuple[float, float, float] | None = None  # lane change (s1, s2, delta r) on this road
    second_half: bool = False  # the leg after a lane change's midpoint, on the new lane
    manoeuvre: Manoeuvre | None = None  # connectors

    def reference(self, s: np.ndarray | float):
        """The optimal trajectory's lateral offset on this leg's lane, and its slope dr/ds."""
        if self.change is None:
            return np.zeros_like(s, dtype=float), np.zeros_like(s, dtype=float)
        s1, s2, delta = self.change
        u = np.clip((s - s1) / (s2 - s1), 0.0, 1.0)
        offset = delta * 0.5 * (1.0 - np.cos(np.pi * u)) - (delta if self.second_half else 0.0)
        slope = np.where((u > 0) & (u < 1), delta * 0.5 * np.pi * np.sin(np.pi * u) / (s2 - s1), 0.0)
        return offset, slope


class Route:
    def __init__(
        self,
        town: Town,
        rng: np.random.Generator,
        lane: int,
        s: float,
        orders: list[Manoeuvre] | None = None,
        horizon: int = 6,
    ):
        self.town, self.rng = town, rng
        self.orders = deque(orders) if orders is not None else None  # None: random, endless
        self.n_orders = None if orders is None else len(orders)
        self.legs: list[Leg] = []
        self.horizon = horizon
        self.current = 0
        self._tail: int | None = None  # lane to plan from next
        self._plan_lane(lane, s)
        self.extend()

    # -- planning -----------------------------------------------------------------------
    @property
    def complete_planning(self) -> bool:
        return self._tail is None

    def extend(self) -> None:
        while self._tail is not None and len(self.legs) - self.current < self.horizon:
            self._plan_lane(self._tail, 0.0)

    def _plan_lane(self, lane: int, s_entry: float) -> None:
        town, topo = self.town, self.town.topology
        info = town.lanes[lane]
        length = float(town.table.length[lane])
        if info.kind == LaneKind.HIGHWAY:
            self.legs.append(Leg(lane, s_entry, length))
            self._tail = int(topo.successor[lane])
            return
        if self.orders is not None and not self.orders:
            self.legs.append(Leg(lane, s_entry, length))
            self._tail = None
            return
        app = town.approaches[info.approach]
        inter = town.intersections[app.intersection]
        if self.orders is None:
            options = sorted(app.connectors)
            manoeuvre = options[self.rng.integers(len(options))]
        else:
            manoeuvre = self.orders.popleft()
            if manoeuvre not in app.connectors:
                done = self.n_orders - len(self.orders) - 1
                possible = ", ".join(m.name.lower() for m in sorted(app.connectors))
                raise RouteError(
                    f"scenario.orders[{done}]: {manoeuvre.name.lower()} is impossible at {inter.name} "
                    f"arriving from the {['east', 'north', 'west', 'south'][app.arm]} (possible: {possible})"
                )
        departures = {int(topo.departs_from[c]): c for c in app.connectors[manoeuvre]}
        depart = lane if lane in departures else min(departures, key=lambda d: abs(topo.number[d] - info.number))
        if depart == lane:
            self.legs.append(Leg(lane, s_entry, length))
        else:
            s1 = max(s_entry + 2.0, length - APPROACH_CLEAR_M - LANE_CHANGE_M)
            s2 = min(s1 + LANE_CHANGE_M, length - 5.0)
            if s2 - s1 < 10.0:
                raise RouteError(
                    f"route: no room to change lanes before {inter.name} ({ARM_NAMES[app.arm]} arm) "
                    f"for a {manoeuvre.name.lower()} turn"
                )
            delta = town.spec.lane_width * (1.0 if topo.number[depart] < info.number else -1.0)
            mid = 0.5 * (s1 + s2)
            self.legs.append(Leg(lane, s_entry, mid, change=(s1, s2, delta)))
            self.legs.append(Leg(depart, mid, length, change=(s1, s2, delta), second_half=True))
        connector = departures[depart]
        self.legs.append(Leg(connector, 0.0, float(town.table.length[connector]), manoeuvre=manoeuvre))
        self._tail = int(topo.successor[connector])

    # -- queries --------------------------------------------------------------------------
    @property
    def leg(self) -> Leg:
        return self.legs[self.current]

    def next_leg(self, offset: int = 1) -> Leg | None:
        i = self.current + offset
        return self.legs[i] if i < len(self.legs) else None

    @property
    def on_last_leg(self) -> bool:
        return self.complete_planning and self.current == len(self.legs) - 1

    def advance(self) -> Leg:
        self.current += 1
        self.extend()
        return self.leg

    def path(self, s: float, horizon_m: float, width: int = 4) -> tuple[np.ndarray, np.ndarray]:
        """Lanes ahead on the route and the distance from the ego to each lane's s = 0,
        padded to ``width`` (repeats of the last lane, infinitely far)."""
        lanes, base = [], []
        offset = -s
        for i in range(self.current, len(self.legs)):
            leg = self.legs[i]
            if i > self.current and not leg.second_half:
                prev = self.legs[i - 1]
                offset += self.town.table.length[prev.lane]
            if offset > horizon_m or len(lanes) == width:
                break
            lanes.append(leg.lane)
            base.append(offset)
        while len(lanes) < width:
            lanes.append(lanes[-1])
            base.append(1e6)
        return np.array(lanes), np.array(base)

    def point_ahead(self, s: float, distance: float) -> tuple[np.ndarray, float]:
        """Position and heading of the optimal trajectory ``distance`` m ahead of s."""
        i, target = self.current, s + distance
        while target > self.legs[i].s_end and i + 1 < len(self.legs):
            nxt = self.legs[i + 1]
            target = target - self.legs[i].s_end + nxt.s_begin if not nxt.second_half else target
            i += 1
        leg = self.legs[i]
        offset, slope = leg.reference(target)
        lane = self.town.hw_lanes[leg.lane]
        return lane.position(target, float(offset)), float(lane.heading_at(target) + np.arctan(slope))

    def command(self, s: float, command_distance: float) -> Command:
        """The navigation command at s on the current leg: the manoeuvre on a connector or
        within ``command_distance`` of one, a lane change from 10 m before it starts."""
        leg = self.leg
        if leg.manoeuvre is not None:
            return leg.manoeuvre.command
        if leg.change is not None and leg.change[0] - 10.0 <= s < leg.change[1]:
            return Command.CHANGE_LANE_LEFT if leg.change[2] > 0 else Command.CHANGE_LANE_RIGHT
        for k in (1, 2):
            nxt = self.next_leg(k)
            if nxt is not None and nxt.manoeuvre is not None:
                road_end = self.town.table.length[leg.lane]
                if road_end - s <= command_distance:
                    return nxt.manoeuvre.command
                break
        return Command.FOLLOW_LANE
