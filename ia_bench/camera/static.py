"""A town's static ground, rasterised once: RGB and labels from the same polygons.

The map is drawn at the camera's scale (pixels per metre; times the camera's supersampling,
so that an anti-aliased frame averages ``samples`` x ``samples`` map pixels per pixel); each
frame is then an affine warp of the part in view (``cv2.warpAffine`` only computes the output
pixels: culling for free) plus the dynamic objects. Textures (asphalt grain, sidewalk tiles,
roofs of every colour, some close to the road's grey) are baked in here so that segmentation
has to be learned rather than read off a colour.
"""

from __future__ import annotations

import itertools

import cv2
import numpy as np

from ia_bench.sim.town import LaneKind, Town
from ia_bench.vocab import SemanticClass as C

ROAD_RGB = (88, 88, 92)
SIDEWALK_RGB = (150, 142, 128)
GRASS_RGB = (78, 104, 64)
MARKING_RGB = (232, 232, 228)
CENTRE_LINE_RGB = {"us": (225, 190, 40), "eu": (232, 232, 228)}  # yellow in the US, white in Europe
ROOF_RGB = np.array(
    [(120, 70, 60), (150, 140, 120), (96, 96, 104), (110, 110, 112), (70, 76, 90), (160, 110, 80), (84, 84, 86)]
)


GRAIN_STD = 7.0  # asphalt and ground grain, grey levels per output pixel


class StaticMap:
    def __init__(self, town: Town, px_per_m: float, margin_m: float, samples: int = 1):
        """``px_per_m``: the camera's output scale; the map is drawn ``samples`` times finer.
        Markings stay at least one output pixel wide (0.15 m lines would otherwise fade to a
        shade no label samples), and the grain is ``samples`` times stronger, so that its mean
        over a pixel's samples has the same spread at any sampling."""
        self.px_per_m, self.samples = px_per_m * samples, samples
        px_per_m = self.px_per_m
        points = np.vstack(town.road_polygons + town.sidewalk_polygons)
        self.x0, self.y0 = points.min(axis=0) - margin_m
        x1, self.y1 = points.max(axis=0) + margin_m
        width, height = int(np.ceil((x1 - self.x0) * px_per_m)), int(np.ceil((self.y1 - self.y0) * px_per_m))
        rng = np.random.default_rng(town.spec.layout_seed)  # a town looks the same in every episode
        self.rgb = np.empty((height, width, 3), np.uint8)
        self.rgb[:] = GRASS_RGB
        self.labels = np.full((height, width), int(C.BACKGROUND), np.uint8)
        self._buildings(rng, width, height)
        for poly in town.road_polygons:
            self._fill(poly, ROAD_RGB, C.ROAD)
        for poly in town.sidewalk_polygons:
            self._fill(poly, SIDEWALK_RGB, C.SIDEWALK)
        self._markings(town)
        self._texture(rng)

    def pixels(self, xy: np.ndarray) -> np.ndarray:
        """Map pixel coordinates (column, row) of world points: north is up."""
        xy = np.asarray(xy, dtype=float)
        return np.stack([(xy[..., 0] - self.x0) * self.px_per_m, (self.y1 - xy[..., 1]) * self.px_per_m], axis=-1)

    def _fill(self, poly: np.ndarray, rgb, label: int) -> None:
        pts = np.round(self.pixels(poly) * 16).astype(np.int32)  # 4 bits of sub-pixel precision
        cv2.fillPoly(self.rgb, [pts], rgb, cv2.LINE_8, 4)  # one polygon per call: no holes where they overlap
        cv2.fillPoly(self.labels, [pts], int(label), cv2.LINE_8, 4)

    def _line(self, a_b: np.ndarray, rgb, width_m: float) -> None:
        p = np.round(self.pixels(a_b)).astype(np.int32)
        thickness = max(self.samples, round(width_m * self.px_per_m))
        cv2.line(self.rgb, tuple(p[0]), tuple(p[1]), rgb, thickness, cv2.LINE_8)
        cv2.line(self.labels, tuple(p[0]), tuple(p[1]), int(C.ROAD_MARKING), thickness, cv2.LINE_8)

    def _buildings(self, rng: np.random.Generator, width: int, height: int) -> None:
        """Roofs everywhere; roads and sidewalks are drawn over them."""
        count = int(width * height / (14 * self.px_per_m) ** 2) + 20  # about one roof per 14 x 14 m
        size_px = (6 + 10 * rng.random((count, 2))) * self.px_per_m
        corners = rng.random((len(size_px), 2)) * (width, height)
        for (cx, cy), (w, h), colour in zip(corners, size_px, ROOF_RGB[rng.integers(len(ROOF_RGB), size=len(size_px))]):
            cv2.rectangle(self.rgb, (int(cx), int(cy)), (int(cx + w), int(cy + h)), tuple(int(c) for c in colour), -1)

    def _texture(self, rng: np.random.Generator) -> None:
        grain = rng.normal(0.0, GRAIN_STD * self.samples, self.labels.shape).astype(np.int16)
        self.rgb[:] = np.clip(self.rgb.astype(np.int16) + grain[..., None], 0, 255).astype(np.uint8)
        step = max(2, round(1.0 * self.px_per_m))  # 1 m sidewalk tiles
        tiles = np.zeros(self.labels.shape, bool)
        tiles[::step, :] = tiles[:, ::step] = True
        self.rgb[tiles & (self.labels == C.SIDEWALK)] -= 25

    def _markings(self, town: Town) -> None:
        spec = town.spec
        centre = CENTRE_LINE_RGB[spec.light_placement]
        for info in town.lanes:
            if info.kind == LaneKind.CONNECTOR:
                continue
            lane = town.hw_lanes[info.index]
            s = np.arange(0.0, lane.length, 1.5)
            if info.number == 0:  # the centre line, solid
                pts = np.array([lane.position(si, 0.5 * lane.width) for si in np.append(s, lane.length)])
                for a, b in itertools.pairwise(pts):
                    self._line(np.array([a, b]), centre, 0.15)
            if info.right >= 0:  # between two lanes of one direction, dashed 3 m / 3 m
                for start in np.arange(0.0, lane.length - 3.0, 6.0):
                    self._line(
                        np.array(
                            [lane.position(start, -0.5 * lane.width), lane.position(start + 3.0, -0.5 * lane.width)]
                        ),
                        MARKING_RGB,
                        0.15,
                    )
        for segment in town.stop_lines:
            self._line(segment, MARKING_RGB, 0.4)
        for poly in town.crosswalk_polygons:  # zebra stripes, 0.5 m wide every metre, along the traffic
            a, b, d = poly[0], poly[1], poly[3]
            across = np.linalg.norm(d - a)
            for t in np.arange(0.25, across - 0.5, 1.0):
                f0, f1 = t / across, (t + 0.5) / across
                self._fill(
                    np.array([a + (d - a) * f0, b + (d - a) * f0, b + (d - a) * f1, a + (d - a) * f1]),
                    MARKING_RGB,
                    C.ROAD_MARKING,
                )
