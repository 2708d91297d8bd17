"""The camera: one frame of RGB (H, W, 3) and labels (H, W) from the world's state.

The camera looks down at the ground, heading-up, from the ego (or from a pose moved
around it: viewpoint augmentation). A frame is the static map warped into view (nearest
neighbour, so labels and pixels come from the same geometry), then vehicles, pedestrians
and traffic lights filled polygon by polygon into both images, then the weather on RGB
only. Lamps are emissive: they are stamped again after the weather.

With ``supersample`` s > 1, the map and the objects are drawn on a grid of s x s samples
per pixel; a pixel's RGB is their mean (anti-aliasing) and its label its centre sample's.
The weather and the sensor noise come after, at the output resolution.
"""

from __future__ import annotations

import weakref

import cv2
import numpy as np

from ia_bench.camera.spec import CameraSpec
from ia_bench.camera.static import StaticMap
from ia_bench.camera.weather import Weather
from ia_bench.sim.world import World
from ia_bench.vocab import LightState
from ia_bench.vocab import SemanticClass as C

# Paints, each more than 5 sensor-noise deviations (Euclidean) from the ground it moves on: a car
# in the road's grey is labelled but all but invisible in the RGB.
VEHICLE_RGB = np.array(
    [
        (110, 28, 48),
        (200, 200, 205),
        (30, 30, 34),
        (170, 30, 35),
        (35, 60, 150),
        (150, 150, 155),
        (20, 110, 60),
        (210, 170, 40),
        (110, 70, 40),
        (240, 240, 240),
        (215, 105, 30),
        (60, 120, 170),
    ]
)
PEDESTRIAN_RGB = np.array([(200, 60, 60), (60, 60, 200), (230, 200, 60), (40, 40, 40), (220, 220, 220), (120, 60, 150)])
LAMP_RGB = {
    int(LightState.RED): (235, 25, 25),
    int(LightState.YELLOW): (245, 200, 25),
    int(LightState.GREEN): (30, 225, 90),
}
HOUSING_RGB = (28, 28, 30)
LIGHT_SIZE_M, LAMP_SIZE_M = 1.2, 0.8  # a few pixels at 288x288, as in the paper
PEDESTRIAN_SIZE_M = 0.6
FORWARD_SIGN = np.array([1.0, 1.0, -1.0, -1.0])[None, :, None]  # the 4 corners of a box
LEFT_SIGN = np.array([1.0, -1.0, -1.0, 1.0])[None, :, None]
VEHICLE_COLOURS = [tuple(int(c) for c in rgb) for rgb in VEHICLE_RGB]
PEDESTRIAN_COLOURS = [tuple(int(c) for c in rgb) for rgb in PEDESTRIAN_RGB]


class Camera:
    def __init__(self, world: World, spec: CameraSpec):
        self.spec, self.world = spec, world
        self.size = spec.resolution
        self.px_per_m = spec.resolution / spec.view_m
        self.centre = np.array([spec.resolution / 2.0, spec.resolution * (1.0 - spec.ego_row)])
        self.radius_m = spec.view_m * 0.8  # any object this far may touch the view
        self.supersample = spec.supersample
        self.map = static_map(world.town, self.px_per_m, spec.view_m, spec.supersample)
        self.weather = Weather(spec, self.px_per_m, self.centre)
        self.light_xy = np.array([a.light_xy for a in world.town.approaches]).reshape(-1, 2)
        self.light_heading = np.array([a.light_heading for a in world.town.approaches])

    def begin_episode(self, rng: np.random.Generator) -> str:
        """Draw this episode's weather (and the generator for per-frame noise)."""
        return self.weather.begin(rng)

    # -- geometry -------------------------------------------------------------------------
    def pose(self, lateral: float = 0.0, yaw: float = 0.0) -> tuple[np.ndarray, float]:
        """The camera's ground position and heading: the ego's, moved ``lateral`` m to its
        left and turned ``yaw`` rad."""
        ego = self.world.ego
        left = np.array([-np.sin(ego.heading), np.cos(ego.heading)])
        return ego.position + lateral * left, ego.heading + yaw

    def world_to_pixel(self, xy: np.ndarray, position: np.ndarray, heading: float) -> np.ndarray:
        """Image (column, row) of world points for a camera at (position, heading):
        forward is up, the camera at ``centre``."""
        d = np.asarray(xy, dtype=float) - position
        c, s = np.cos(heading), np.sin(heading)
        col = self.centre[0] + self.px_per_m * (d[..., 0] * s - d[..., 1] * c)
        row = self.centre[1] - self.px_per_m * (d[..., 0] * c + d[..., 1] * s)
        return np.stack([col, row], axis=-1)

    def _map_to_image(self, position: np.ndarray, heading: float) -> np.ndarray:
        """The 2x3 affine that takes static-map pixels to image pixels."""
        m = self.map
        c, s = np.cos(heading), np.sin(heading)
        dx, dy = (m.x0 - position[0]) * self.px_per_m, (m.y1 - position[1]) * self.px_per_m
        return np.array([[s, c, self.centre[0] + s * dx - c * dy], [-c, s, self.centre[1] - c * dx - s * dy]])

    # -- a frame --------------------------------------------------------------------------
    def render(self, lateral: float = 0.0, yaw: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        position, heading = self.pose(lateral, yaw)
        n = self.supersample
        affine = self._map_to_image(position, heading)
        affine[:, 2] = self._to_samples(affine[:, 2])  # the rotation part is the same at both scales
        size = (self.size * n, self.size * n)
        rgb = cv2.warpAffine(self.map.rgb, affine, size, flags=cv2.INTER_NEAREST, borderValue=(78, 104, 64))
        labels = cv2.warpAffine(self.map.labels, affine, size, flags=cv2.INTER_NEAREST, borderValue=int(C.BACKGROUND))
        lamps = self._draw_objects(rgb, labels, position, heading)
        if n > 1:
            # the mean of each pixel's n x n samples
            rgb = cv2.resize(rgb, (self.size, self.size), interpolation=cv2.INTER_AREA)
            labels = np.ascontiguousarray(labels[n // 2 :: n, n // 2 :: n])  # the label at each pixel's centre
        self.weather.apply(rgb, labels)
        for corners, colour in lamps:  # emissive: as bright in fog or at night
            cv2.fillConvexPoly(rgb, _fixed_point(corners), colour, cv2.LINE_8, 4)
        return rgb, labels

    def _to_samples(self, pixels: np.ndarray) -> np.ndarray:
        """Image coordinates (pixel centres at integers) -> the sample grid's: pixel i's n
        samples are n * i, ..., n * i + n - 1, centred on n * i + (n - 1) / 2."""
        n = self.supersample
        return n * pixels + (n - 1) / 2.0

    def _in_view(self, xy: np.ndarray, position: np.ndarray) -> np.ndarray:
        d = xy - position
        return np.flatnonzero(d[:, 0] ** 2 + d[:, 1] ** 2 < self.radius_m**2)

    def _polygons(self, corners: np.ndarray) -> np.ndarray:
        """Polygons' corners (..., 4, 2) in image pixels -> the sample grid's, fixed point: all
        of a frame's in one pass (per polygon, these small ops cost more than the fills)."""
        return _fixed_point(self._to_samples(corners))

    @staticmethod
    def _fill(rgb, labels, polygon: np.ndarray, colour, label: int) -> None:
        """One polygon (``_polygons``) into the sample grid's RGB and labels."""
        cv2.fillConvexPoly(rgb, polygon, colour, cv2.LINE_8, 4)
        cv2.fillConvexPoly(labels, polygon, int(label), cv2.LINE_8, 4)

    def _boxes(self, centres, headings, lengths, widths, position, heading) -> np.ndarray:
        """Image corners (K, 4, 2) of oriented rectangles, built in pixel space: a heading
        phi relative to the camera's points up-image at (-sin phi, -cos phi)."""
        phi = headings - heading
        c, s = np.cos(phi), np.sin(phi)
        half_l, half_w = 0.5 * self.px_per_m * lengths, 0.5 * self.px_per_m * widths
        forward = np.stack([-s * half_l, -c * half_l], axis=-1)[:, None, :]  # (K, 1, 2)
        left = np.stack([-c * half_w, s * half_w], axis=-1)[:, None, :]
        return self.world_to_pixel(centres, position, heading)[:, None, :] + FORWARD_SIGN * forward + LEFT_SIGN * left

    def _draw_objects(self, rgb, labels, position, heading) -> list:
        """Vehicles, pedestrians, and each approach's light where the world puts it (EU near
        side, US far side: a dark housing with a lamp in the state's colour), one polygon
        per fill. All boxes are built in one vectorised pass. Returns the lamps (corners in
        image pixels, colour)."""
        traffic, peds, lights = self.world.traffic, self.world.pedestrians, self.world.lights
        cars = self._in_view(traffic.position, position)
        walkers = np.flatnonzero(peds.active)
        walkers = walkers[self._in_view(peds.position[walkers], position)]
        poles = self._in_view(self.light_xy, position)
        k1, k2 = len(cars), len(cars) + len(walkers)
        boxes = self._boxes(
            np.concatenate([traffic.position[cars], peds.position[walkers], self.light_xy[poles]]),
            np.concatenate([traffic.heading[cars], np.zeros(len(walkers)), self.light_heading[poles]]),
            np.concatenate(
                [traffic.length[cars], np.full(len(walkers), PEDESTRIAN_SIZE_M), np.full(len(poles), LIGHT_SIZE_M)]
            ),
            np.concatenate(
                [traffic.width[cars], np.full(len(walkers), PEDESTRIAN_SIZE_M), np.full(len(poles), LIGHT_SIZE_M)]
            ),
            position,
            heading,
        )
        polygons = self._polygons(boxes)
        for polygon, colour in zip(polygons[:k1], (traffic.color[cars] % len(VEHICLE_COLOURS)).tolist()):
            self._fill(rgb, labels, polygon, VEHICLE_COLOURS[colour], C.MOVING_OBSTACLE)
        for polygon, colour in zip(polygons[k1:k2], (peds.ids[walkers] % len(PEDESTRIAN_COLOURS)).tolist()):
            self._fill(rgb, labels, polygon, PEDESTRIAN_COLOURS[colour], C.MOVING_OBSTACLE)
        housings = boxes[k2:]
        centres = housings.mean(axis=1, keepdims=True)
        lamps = centres + (housings - centres) * (LAMP_SIZE_M / LIGHT_SIZE_M)
        colours = [LAMP_RGB[state] for state in lights.state[poles].tolist()]
        for housing, lamp, colour in zip(polygons[k2:], self._polygons(lamps), colours):
            self._fill(rgb, labels, housing, HOUSING_RGB, C.TRAFFIC_LIGHT)
            self._fill(rgb, labels, lamp, colour, C.TRAFFIC_LIGHT)
        return list(zip(lamps, colours))


def _fixed_point(corners: np.ndarray) -> np.ndarray:
    """Polygon corners for OpenCV's fills with 4 fractional bits (``shift=4``)."""
    return np.round(corners * 16).astype(np.int32)


_MAPS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # town -> {(px/m, margin, samples): map}


def static_map(town, px_per_m: float, margin_m: float, samples: int = 1) -> StaticMap:
    """The town's static map at this scale, built once per process and shared by cameras."""
    maps = _MAPS.setdefault(town, {})
    key = (round(px_per_m, 6), margin_m, samples)
    if key not in maps:
        maps[key] = StaticMap(town, px_per_m, margin_m, samples)
    return maps[key]
