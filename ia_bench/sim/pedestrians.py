"""Pedestrians: walkers on the town's walking graph, stepped as arrays.

They walk sidewalks and corners, cross at crosswalks when the traffic they cross has red
(long enough to finish), and sometimes cross mid-block. Evaluation mode adds pedestrians
spawned crossing ahead of the ego (:meth:`spawn_crossing`); they leave once across.
Drivers yield to anyone ``crossing``; nobody on a sidewalk is ever in a lane.
"""

from __future__ import annotations

import numpy as np

from ia_bench.sim.idm import MOVING_SPEED as MOVING
from ia_bench.sim.lights import TrafficLights
from ia_bench.sim.spec import TrafficSpec
from ia_bench.sim.town import Town, WalkKind

RADIUS = 0.35  # m, for collisions
# m: a crosser this close to a centred driver's lane centre blocks it (half a car, RADIUS, 0.3 m)
BLOCKING_HALF_WIDTH = 1.6
APPROACH_MARGIN = 0.8  # m: ...and one walking in, from this much further out (a driver's turn-in)
SPAWN_SLOTS = 4  # room for pedestrians spawned by the evaluation protocol


class Pedestrians:
    def __init__(self, town: Town, spec: TrafficSpec, rng: np.random.Generator, count: int):
        self.town, self.spec, self.rng = town, spec, rng
        graph = town.walk
        capacity = count + SPAWN_SLOTS
        self.position = np.zeros((capacity, 2))
        self.goal = np.zeros((capacity, 2))
        self.speed = rng.uniform(*spec.pedestrian_speed, capacity)
        self.active = np.zeros(capacity, dtype=bool)
        self.crossing = np.zeros(capacity, dtype=bool)
        self.waiting_for = np.full(capacity, -1)  # approach whose red a pedestrian waits for
        self.wait_needed = np.zeros(capacity)
        self.spawned = np.zeros(capacity, dtype=bool)
        self.target_node = np.full(capacity, -1)
        self.came_by = np.full(capacity, -1)  # edge walked last
        self.waypoints: list[list[tuple[np.ndarray, bool]]] = [[] for _ in range(capacity)]
        self.ids = np.arange(capacity)  # stable identity for "pedestrian passed" bookkeeping
        self._next_id = capacity
        walkable = [e for e, (_, _, kind, _) in enumerate(graph.edges) if kind != WalkKind.CROSSWALK]
        for i in range(count):
            e = walkable[rng.integers(len(walkable))]
            a, b, _, _ = graph.edges[e]
            if rng.random() < 0.5:
                a, b = b, a
            f = rng.random()
            self.position[i] = (1 - f) * graph.nodes[a] + f * graph.nodes[b]
            self.goal[i], self.target_node[i], self.came_by[i] = graph.nodes[b], b, e
            self.active[i] = True

    def crossing_positions(self) -> np.ndarray:
        """Positions of pedestrians that may be in a lane (crossing a road)."""
        return self.position[self.active & self.crossing]

    def spawn_crossing(self, start: np.ndarray, end: np.ndarray) -> bool:
        """Add a pedestrian at ``start`` that walks straight to ``end`` and then leaves."""
        free = np.flatnonzero(~self.active[-SPAWN_SLOTS:])
        if len(free) == 0:
            return False
        i = len(self.active) - SPAWN_SLOTS + free[0]
        self.position[i], self.goal[i] = start, end
        self.active[i] = self.crossing[i] = self.spawned[i] = True
        self.waiting_for[i], self.target_node[i], self.waypoints[i] = -1, -1, []
        self.ids[i], self._next_id = self._next_id, self._next_id + 1
        return True

    def crossing_motion(self) -> np.ndarray:
        """Unit walking directions of the pedestrians in :meth:`crossing_positions`."""
        mask = self.active & self.crossing
        delta = self.goal[mask] - self.position[mask]
        return delta / np.maximum(np.hypot(delta[:, 0], delta[:, 1]), 1e-9)[:, None]

    def step(self, dt: float, lights: TrafficLights, hold: np.ndarray, bodies: tuple[np.ndarray, ...]) -> None:
        """Advance everyone by ``dt``. Crossers flagged in ``hold`` (aligned with
        :meth:`crossing_positions`) wait this tick for a moving car (``idm.pedestrian_gaps``);
        crossers whose next stride would touch a moving vehicle wait too. Nobody waits for
        a stopped vehicle, so no cycle of waiting can form. ``bodies``: positions, headings,
        lengths, widths and speeds of all vehicles and the ego."""
        walking = self.active & (self.waiting_for < 0)
        crossers = np.flatnonzero(self.active & self.crossing)
        walking[crossers[hold]] = False
        if len(crossers):
            walking[crossers[self._stride_touches(crossers, dt, *bodies)]] = False
        waiting = self.active & (self.waiting_for >= 0)
        if waiting.any():
            go = waiting & (lights.red_remaining[np.maximum(self.waiting_for, 0)] >= self.wait_needed)
            self.crossing[go], self.waiting_for[go] = True, -1
        delta = self.goal - self.position
        dist = np.hypot(delta[:, 0], delta[:, 1])
        stride = self.speed * dt
        frac = np.where(walking, np.minimum(1.0, stride / np.maximum(dist, 1e-9)), 0.0)
        self.position += delta * frac[:, None]
        for i in np.flatnonzero(walking & (dist <= stride)):
            self._arrive(i)

    def _stride_touches(self, idx, dt, positions, headings, lengths, widths, speeds) -> np.ndarray:
        step = self.goal[idx] - self.position[idx]
        step *= np.minimum(1.0, self.speed[idx] * dt / np.maximum(np.hypot(step[:, 0], step[:, 1]), 1e-9))[:, None]
        d = self.position[idx][:, None, :] - positions[None]  # (P, K, 2)
        close = ((d[..., 0] ** 2 + d[..., 1] ** 2) < 100.0).any(axis=0) & (speeds > MOVING)  # moving, within 10 m
        if not close.any():
            return np.zeros(len(idx), dtype=bool)
        positions, headings, lengths, widths = positions[close], headings[close], lengths[close], widths[close]
        rel = (self.position[idx] + step)[:, None, :] - positions[None]  # (P, K, 2)
        c, s = np.cos(headings), np.sin(headings)
        lon = rel[..., 0] * c + rel[..., 1] * s
        lat = -rel[..., 0] * s + rel[..., 1] * c
        return ((np.abs(lon) < 0.5 * lengths + RADIUS + 0.1) & (np.abs(lat) < 0.5 * widths + RADIUS + 0.1)).any(axis=1)

    def _arrive(self, i: int) -> None:
        if self.waypoints[i]:
            self.goal[i], self.crossing[i] = self.waypoints[i].pop(0)
            return
        if self.spawned[i]:
            self.active[i] = self.crossing[i] = False
            return
        graph, rng = self.town.walk, self.rng
        node = self.target_node[i]
        options = [e for e in graph.adjacency[node] if e != self.came_by[i]] or graph.adjacency[node]
        e = options[rng.integers(len(options))]
        a, b, kind, approach = graph.edges[e]
        other = b if a == node else a
        self.came_by[i], self.target_node[i] = e, other
        self.goal[i], self.crossing[i] = graph.nodes[other], False
        if kind == WalkKind.CROSSWALK:
            self.waiting_for[i] = approach
            self.wait_needed[i] = np.linalg.norm(graph.nodes[other] - graph.nodes[node]) / self.speed[i] + 2.0
        elif kind == WalkKind.SIDEWALK and rng.random() < self.spec.jaywalk_prob:
            self._jaywalk(i, e, node, other)

    def _jaywalk(self, i: int, edge: int, node: int, other: int) -> None:
        """Cross mid-block to the opposite sidewalk, then walk on in the same direction."""
        graph = self.town.walk
        twin = graph.twin[edge]
        ta, tb = graph.edges[twin][:2]
        forward = graph.edges[edge][0] == node  # walking the edge a -> b
        t_from, t_to = (ta, tb) if forward else (tb, ta)
        f = self.rng.uniform(0.3, 0.7)
        here = (1 - f) * graph.nodes[node] + f * graph.nodes[other]
        there = (1 - f) * graph.nodes[t_from] + f * graph.nodes[t_to]
        self.goal[i] = here
        self.waypoints[i] = [(there, True), (graph.nodes[t_to], False)]
        self.came_by[i], self.target_node[i] = twin, t_to
