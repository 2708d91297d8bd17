"""A raster of what the ground is (road, sidewalk, neither), for off-road tests in O(1)."""

from __future__ import annotations

from enum import IntEnum

import cv2
import numpy as np


class Ground(IntEnum):
    OFF = 0  # buildings, grass: a static collision
    ROAD = 1
    SIDEWALK = 2


class SurfaceMap:
    def __init__(self, road_polygons, sidewalk_polygons, resolution: float = 0.25, margin: float = 10.0):
        points = np.vstack(list(road_polygons) + list(sidewalk_polygons))
        self.origin = points.min(axis=0) - margin
        self.resolution = resolution
        size = np.ceil((points.max(axis=0) + margin - self.origin) / resolution).astype(int)
        self.grid = np.zeros((size[1], size[0]), dtype=np.uint8)
        for kind, polygons in ((Ground.ROAD, road_polygons), (Ground.SIDEWALK, sidewalk_polygons)):
            for poly in polygons:  # one fillPoly per polygon: overlapping ones would leave holes
                cv2.fillPoly(self.grid, [self._pixels(poly)], int(kind))

    def _pixels(self, xy: np.ndarray) -> np.ndarray:
        return np.round((xy - self.origin) / self.resolution).astype(np.int32)

    def at(self, xy: np.ndarray) -> np.ndarray:
        """Ground under world points (..., 2); OFF outside the map."""
        ij = np.floor((np.asarray(xy) - self.origin) / self.resolution + 0.5).astype(int)
        h, w = self.grid.shape
        inside = (ij[..., 0] >= 0) & (ij[..., 0] < w) & (ij[..., 1] >= 0) & (ij[..., 1] < h)
        out = np.zeros(ij.shape[:-1], dtype=np.uint8)
        out[inside] = self.grid[ij[..., 1][inside], ij[..., 0][inside]]
        return out
