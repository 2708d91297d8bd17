"""Background vehicles: IDM car following on routes, stepped as arrays.

Each vehicle knows its lane from its route - ``route[i] = (current, next, after)`` lane
indices - so nothing ever scans the network for a vehicle's lane. Per tick, for all
vehicles at once: leaders along the 3 route lanes (other vehicles and the ego; on a
connector, also those just inside its siblings, which leave the same lane), red stop lines
and blocked intersection boxes, pedestrians crossing the path, curve speed limits; then IDM,
integration, lane transitions (planned one lane further in Python, about one vehicle a tick)
and lane changes where a route needs the other lane of a two-lane road.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ia_bench.sim.idm import FAR, idm_acceleration, pedestrian_gaps, vehicle_gaps
from ia_bench.sim.lights import TrafficLights, must_stop
from ia_bench.sim.pedestrians import APPROACH_MARGIN, BLOCKING_HALF_WIDTH
from ia_bench.sim.spec import TrafficSpec
from ia_bench.sim.town import LaneKind, Town

VEHICLE_LENGTH = 4.6
VEHICLE_WIDTH = 1.9
MAX_DECEL = 8.0  # physical braking limit (m/s^2)
VEHICLE_REACH_M = 60.0  # background drivers look for pedestrians this far (farther ones cannot matter to IDM)
# connectors leaving one lane overlap over their first metres (a right turn's arc is 1 m aside at 4 m)
CONNECTOR_OVERLAP_M = 4.0


@dataclass
class Occupant:
    """The ego, as the traffic sees it: the lanes it occupies (two while it straddles a lane
    line) and the path it drives, so that one vectorised pass perceives for every driver."""

    lanes: np.ndarray  # (k,) lanes it is in
    s: np.ndarray  # (k,) its centre's coordinate on each
    length: float
    speed: float
    path_lanes: np.ndarray  # (PATH_WIDTH,) route lanes ahead
    path_base: np.ndarray  # (PATH_WIDTH,) distance from its centre to each lane's s = 0
    position: np.ndarray  # (2,)
    reach: float  # how far it looks for pedestrians (m)
    lateral: float = 0.0  # its offset from its lane's centre (m): it keeps a wider band clear of pedestrians


@dataclass
class Perception:
    """What the traffic's pass found for the ego, and which crossers must hold."""

    vehicle_gap: float  # bumper gap to the nearest vehicle on the ego's path
    pedestrian_gap: float  # ...to the nearest crossing pedestrian on it
    hold: np.ndarray  # (P,) crossers that must wait for a moving driver


PATH_WIDTH = 4  # lanes per driver's path: a vehicle's 3 route lanes (padded), the ego's 4


class BackgroundTraffic:
    def __init__(
        self,
        town: Town,
        spec: TrafficSpec,
        rng: np.random.Generator,
        count: int,
        keep_clear: list[tuple[int, float]] = (),
    ):
        self.town, self.spec, self.rng = town, spec, rng
        self.topo = town.topology
        n = count
        self.route = np.zeros((n, 3), dtype=int)
        self.s = np.zeros(n)
        self.length = np.full(n, VEHICLE_LENGTH)
        self.width = np.full(n, VEHICLE_WIDTH)
        self.desired_speed = spec.desired_speed_kmh / 3.6 * rng.uniform(1 - spec.speed_spread, 1 + spec.speed_spread, n)
        self.speed = self.desired_speed * rng.uniform(0.3, 0.9, n)
        self.lateral = np.zeros(n)  # remaining offset of a lane change in progress (m, left +)
        self.prev_lane = np.full(n, -1)  # the lane a vehicle is leaving while ``lateral`` != 0
        self.color = rng.integers(0, 1 << 24, n)  # RGB packed; the camera picks its palette from it
        # Per lane, the square of its curve speed sqrt(a_lat R) (inf on straight lanes).
        self._curve_speed2 = np.where(town.table.is_arc, spec.lateral_accel_max * town.table.radius, np.inf)
        self._spawn(keep_clear)
        self.position, self.heading = self.poses()

    @property
    def lane(self) -> np.ndarray:
        return self.route[:, 0]

    def __len__(self) -> int:
        return len(self.s)

    # -- routes -----------------------------------------------------------------------
    def _plan_after(self, lane: int) -> int:
        """The lane after ``lane``: a random manoeuvre and departure lane at an approach."""
        successor = self.topo.successor[lane]
        if successor >= 0:
            return int(successor)
        app = self.town.approaches[self.topo.stop_approach[lane]]
        options = [c for cs in app.connectors.values() for c in cs]
        return options[self.rng.integers(len(options))]

    def _spawn(self, keep_clear) -> None:
        roads = self.town.road_lanes()
        weights = self.town.table.length[roads] / self.town.table.length[roads].sum()
        taken: list[tuple[int, float]] = list(keep_clear)
        for i in range(len(self)):
            for _ in range(200):
                lane = int(self.rng.choice(roads, p=weights))
                s = self.rng.uniform(5.0, self.town.table.length[lane] - 5.0)
                if all(other != lane or abs(s - s2) > 12.0 for other, s2 in taken):
                    break
            else:
                raise RuntimeError(
                    f"could not place {len(self)} vehicles in town {self.town.spec.name}: lower traffic.vehicles"
                )
            taken.append((lane, s))
            self.route[i, 0], self.s[i] = lane, s
            self.route[i, 1] = self._plan_after(lane)
            self.route[i, 2] = self._plan_after(self.route[i, 1])

    def poses(self) -> tuple[np.ndarray, np.ndarray]:
        return self.town.table.pose(self.lane, self.s, self.lateral)

    # -- one tick -------------------------------------------------------------------------
    def step(
        self, dt: float, lights: TrafficLights, crossers: tuple[np.ndarray, np.ndarray], ego: Occupant
    ) -> Perception:
        """Advance all vehicles by ``dt``. crossers: positions and walking directions of
        crossing pedestrians. Leaders and pedestrians are found for the vehicles and the ego
        in one pass (the ego's row is the last)."""
        topo, table, spec = self.topo, self.town.table, self.spec
        n = len(self)
        lanes = self.route
        base = np.zeros((n, 3))
        base[:, 0] = -self.s
        base[:, 1] = table.length[lanes[:, 0]] - self.s
        base[:, 2] = base[:, 1] + table.length[lanes[:, 1]]
        paths = np.vstack([np.column_stack([lanes, lanes[:, 2]]), ego.path_lanes])  # (n + 1, PATH_WIDTH)
        bases = np.vstack([np.column_stack([base, np.full(n, 1e6)]), ego.path_base])
        lengths = np.append(self.length, ego.length)
        speeds = np.append(self.speed, ego.speed)

        # Leaders: every vehicle (twice while it changes lanes) and the ego.
        k = len(ego.lanes)
        cand_lanes = np.concatenate([lanes[:, 0], np.where(self.prev_lane >= 0, self.prev_lane, -2), ego.lanes])
        cand_s = np.concatenate([self.s, self.s, ego.s])
        cand_len = np.concatenate([self.length, self.length, np.full(k, ego.length)])
        cand_speed = np.concatenate([self.speed, self.speed, np.full(k, ego.speed)])
        leaders = _with_siblings(topo.siblings, cand_lanes, cand_s, cand_len, cand_speed)
        all_gaps, all_speeds = vehicle_gaps(paths, bases, lengths, *leaders)
        lead_gap, lead_speed = all_gaps[:n], all_speeds[:n]
        positions = np.vstack([self.position, ego.position])
        reach = np.append(np.full(n, VEHICLE_REACH_M), ego.reach)
        band = BLOCKING_HALF_WIDTH + np.abs(np.append(self.lateral, ego.lateral))
        ped_gaps, hold = pedestrian_gaps(
            table, paths, bases, lengths, speeds, positions, reach, *crossers, band, APPROACH_MARGIN
        )
        perception = Perception(float(all_gaps[n]), float(ped_gaps[n]), hold)
        ped_gap = ped_gaps[:n]
        if n == 0:
            return perception

        # Stop lines (on the current and next lane): red (or stoppable yellow), or green into
        # a box that another approach's traffic still occupies.
        on_conn = np.concatenate([topo.connector_approach[lanes[:, 0]], topo.connector_approach[ego.lanes]])
        in_box = np.zeros(len(lights.state), dtype=bool)
        in_box[on_conn[on_conn >= 0]] = True
        busy = np.bincount(topo.approach_intersection[in_box], minlength=len(self.town.intersections))
        blocked = busy[topo.approach_intersection] > in_box  # someone else's traffic is in the box
        ahead = lanes[:, :2]
        app = topo.stop_approach[ahead]
        gap = base[:, :2] + topo.stop_s[ahead] - 0.5 * self.length[:, None]
        speed2 = np.broadcast_to(self.speed[:, None], gap.shape)
        stop = (
            (app >= 0) & (gap > 0) & (must_stop(lights.state[app], gap, speed2, spec.idm_comfort_decel) | blocked[app])
        )
        stop_gap = np.where(stop, gap, FAR).min(axis=1)

        # Curve speeds: slow down ahead of arcs to v = sqrt(a_lat R).
        reach = np.sqrt(self._curve_speed2[lanes] + 2.0 * spec.idm_comfort_decel * np.maximum(base, 0.0))
        v0 = np.minimum(self.desired_speed, reach.min(axis=1))

        gaps = np.stack([lead_gap, stop_gap, ped_gap], axis=1)
        obstacle_speed = np.stack([lead_speed, np.zeros(n), np.zeros(n)], axis=1)
        accel = idm_acceleration(
            self.speed,
            v0,
            gaps,
            obstacle_speed,
            spec.idm_max_accel,
            spec.idm_comfort_decel,
            spec.idm_time_headway_s,
            spec.idm_min_gap_m,
        )
        accel = np.maximum(accel, -MAX_DECEL)
        new_speed = np.maximum(self.speed + accel * dt, 0.0)
        self.s += 0.5 * (self.speed + new_speed) * dt
        self.speed = new_speed

        self._change_lanes(dt, cand_lanes, cand_s, cand_len)
        for i in np.flatnonzero(self.s > table.length[self.route[:, 0]]):
            while self.s[i] > table.length[self.route[i, 0]]:
                self.s[i] -= table.length[self.route[i, 0]]
                self.route[i, :2] = self.route[i, 1:]
                self.route[i, 2] = self._plan_after(self.route[i, 1])
                self.prev_lane[i], self.lateral[i] = -1, 0.0
        self.position, self.heading = self.poses()
        return perception

    def _change_lanes(self, dt: float, cand_lanes, cand_s, cand_len) -> None:
        """Start the lane changes routes need, when the target lane has room; finish those
        under way; re-plan a vehicle that reached its approach in the wrong lane."""
        topo, table, w = self.topo, self.town.table, self.town.spec.lane_width
        lane = self.route[:, 0]
        depart = topo.departs_from[self.route[:, 1]]
        need = np.flatnonzero(
            (depart >= 0) & (depart != lane) & (self.prev_lane < 0) & (topo.kind[lane] == LaneKind.ROAD)
        )
        if len(need):
            lane, s = lane[need], self.s[need]
            target = np.where(topo.number[depart[need]] < topo.number[lane], topo.left[lane], topo.right[lane])
            room = 0.5 * (cand_len[None, :] + self.length[need, None]) + 3.0 + 0.8 * self.speed[need, None]
            blocked = ((cand_lanes[None, :] == target[:, None]) & (np.abs(cand_s[None, :] - s[:, None]) < room)).any(
                axis=1
            )
            go = ~blocked & (s > 10.0)  # not where traffic merges in from the box
            for i, old, new in zip(need[go], lane[go], target[go]):
                self.prev_lane[i], self.route[i, 0] = old, new
                self.lateral[i] = w if new == topo.right[old] else -w
            late = ~go & (s > table.length[lane] - 20.0)
            for i, old in zip(need[late], lane[late]):  # missed it: take any manoeuvre from this lane
                app = self.town.approaches[topo.stop_approach[old]]
                options = [c for cs in app.connectors.values() for c in cs if topo.departs_from[c] == old]
                self.route[i, 1] = options[self.rng.integers(len(options))]
                self.route[i, 2] = self._plan_after(self.route[i, 1])
        moving = self.prev_lane >= 0
        if moving.any():
            step = w / self.spec.lane_change_s * dt
            self.lateral[moving] -= np.clip(self.lateral[moving], -step, step)
            done = moving & (self.lateral == 0.0)
            self.prev_lane[done] = -1


def _with_siblings(siblings: np.ndarray, lanes, s, lengths, speeds) -> tuple[np.ndarray, ...]:
    """The candidate leaders, plus those whose rear is within CONNECTOR_OVERLAP_M of a
    connector's start repeated on its siblings (at the same s): there the connectors leaving
    one lane overlap, and a car turning right still blocks the one going straight behind it."""
    start = np.flatnonzero((lanes >= 0) & (s - 0.5 * lengths < CONNECTOR_OVERLAP_M))
    row, column = np.nonzero(siblings[lanes[start]] >= 0)
    copies = start[row]
    return (
        np.concatenate([lanes, siblings[lanes[copies], column]]),
        np.concatenate([s, s[copies]]),
        np.concatenate([lengths, lengths[copies]]),
        np.concatenate([speeds, speeds[copies]]),
    )
