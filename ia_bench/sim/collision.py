"""Vectorised overlap tests between oriented rectangles and discs."""

from __future__ import annotations

import numpy as np


def rectangles_overlap(center, heading, length, width, centers, headings, lengths, widths) -> np.ndarray:
    """Separating-axis test of one rectangle against K others. Returns (K,) bool."""
    if len(centers) == 0:
        return np.zeros(0, dtype=bool)
    k = len(centers)
    a = np.array([[np.cos(heading), np.sin(heading)], [-np.sin(heading), np.cos(heading)]])  # (2, 2) rows: axes of A
    b = np.stack(
        [np.stack([np.cos(headings), np.sin(headings)], -1), np.stack([-np.sin(headings), np.cos(headings)], -1)],
        axis=1,
    )  # (K, 2, 2) axes of each B
    half_a = np.array([length, width]) / 2  # (2,)
    half_b = np.stack([np.broadcast_to(lengths, k), np.broadcast_to(widths, k)], -1) / 2  # (K, 2)
    axes = np.concatenate([np.broadcast_to(a, (k, 2, 2)), b], axis=1)  # (K, 4, 2) candidate separating axes
    distance = np.abs(np.einsum("knd,kd->kn", axes, centers - center))  # (K, 4) centre gap on each axis
    reach_a = np.abs(axes @ a.T) @ half_a  # (K, 4) A's half extent on each axis
    reach_b = (np.abs(axes @ b.transpose(0, 2, 1)) * half_b[:, None, :]).sum(-1)  # (K, 4)
    return (distance <= reach_a + reach_b).all(axis=1)


def discs_touch_rectangle(center, heading, length, width, points, radius) -> np.ndarray:
    """Whether discs of ``radius`` at points (P, 2) touch the rectangle. Returns (P,) bool."""
    d = points - center
    c, s = np.cos(heading), np.sin(heading)
    lon = d[:, 0] * c + d[:, 1] * s
    lat = -d[:, 0] * s + d[:, 1] * c
    return (np.abs(lon) <= length / 2 + radius) & (np.abs(lat) <= width / 2 + radius)
