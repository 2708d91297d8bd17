"""Vectorised lane geometry: every lane of a town as rows of numpy arrays.

highway-env's lane classes answer one point at a time; the world asks for hundreds of
points per tick (every vehicle's pose, every pedestrian's projection on a path). This
table mirrors the town's ``StraightLane`` and ``CircularLane`` objects as arrays so that
one call answers all of them, with the same conventions as highway-env:

* frame: x east, y north, heading counter-clockwise from +x (radians);
* ``position(s, r)``: ``s`` along the lane from its start, ``r`` lateral, positive to the
  left of the direction of travel;
* an arc's ``turn`` is +1 when it turns left (highway-env's ``clockwise=True``, which is
  clockwise on its y-down screen) and -1 when it turns right.
"""

from __future__ import annotations

import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, StraightLane


def wrap_angle(angle: np.ndarray | float) -> np.ndarray | float:
    """Wrap to [-pi, pi)."""
    return (angle + np.pi) % (2 * np.pi) - np.pi


class LaneTable:
    """Arrays of lane geometry, indexed by the town's global lane index."""

    def __init__(self, lanes: list[AbstractLane]):
        n = len(lanes)
        self.length = np.zeros(n)
        self.is_arc = np.zeros(n, dtype=bool)
        self.start = np.zeros((n, 2))
        self.direction = np.zeros((n, 2))
        self.center = np.zeros((n, 2))
        self.radius = np.ones(n)
        self.phase0 = np.zeros(n)
        self.turn = np.zeros(n)
        for i, lane in enumerate(lanes):
            self.length[i] = lane.length
            if isinstance(lane, CircularLane):
                self.is_arc[i] = True
                self.center[i] = lane.center
                self.radius[i] = lane.radius
                self.phase0[i] = lane.start_phase
                self.turn[i] = lane.direction
            elif isinstance(lane, StraightLane):
                self.start[i] = lane.start
                self.direction[i] = lane.direction
            else:
                raise TypeError(f"lane {i}: unsupported lane class {type(lane).__name__}")
        self.heading0 = np.arctan2(self.direction[:, 1], self.direction[:, 0])

    def __len__(self) -> int:
        return len(self.length)

    def pose(self, lane: np.ndarray, s: np.ndarray, r: np.ndarray | float = 0.0):
        """World positions (..., 2) and headings (...) of points at (s, r) on lanes."""
        lane = np.asarray(lane)
        s = np.asarray(s, dtype=float)
        arc = self.is_arc[lane]
        # Straight: start + s * direction + r * left normal (-dy, dx).
        dx, dy = self.direction[lane, 0], self.direction[lane, 1]
        x = self.start[lane, 0] + s * dx - r * dy
        y = self.start[lane, 1] + s * dy + r * dx
        # Arc: centre + (R - r * turn) * (cos phi, sin phi), phi = phase0 + turn * s / R.
        turn, radius = self.turn[lane], self.radius[lane]
        phi = self.phase0[lane] + turn * s / radius
        rho = radius - r * turn
        x = np.where(arc, self.center[lane, 0] + rho * np.cos(phi), x)
        y = np.where(arc, self.center[lane, 1] + rho * np.sin(phi), y)
        heading = np.where(arc, phi + turn * (np.pi / 2), self.heading0[lane])
        return np.stack([x, y], axis=-1), heading

    def local(self, lane: np.ndarray, xy: np.ndarray, with_heading: bool = False):
        """Lane coordinates (s, r) of world points ``xy`` (..., 2) on lanes ``lane`` (...),
        and with ``with_heading`` the lane's heading there."""
        lane = np.asarray(lane)
        xy = np.asarray(xy, dtype=float)
        px, py = xy[..., 0], xy[..., 1]
        arc = self.is_arc[lane]
        ex, ey = px - self.start[lane, 0], py - self.start[lane, 1]
        dx, dy = self.direction[lane, 0], self.direction[lane, 1]
        cx, cy = px - self.center[lane, 0], py - self.center[lane, 1]
        phase0, turn, radius = self.phase0[lane], self.turn[lane], self.radius[lane]
        dphi = wrap_angle(np.arctan2(cy, cx) - phase0)
        s = np.where(arc, turn * dphi * radius, ex * dx + ey * dy)
        r = np.where(arc, turn * (radius - np.hypot(cx, cy)), ey * dx - ex * dy)
        if not with_heading:
            return s, r
        return s, r, np.where(arc, phase0 + dphi + turn * (np.pi / 2), self.heading0[lane])


def clamp(x: float, lo: float, hi: float) -> float:
    """Scalar clip (``np.clip`` costs microseconds on Python floats)."""
    return float(min(max(x, lo), hi))
