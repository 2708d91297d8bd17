"""Weather and sensor noise: changes the RGB image, never the labels.

Every preset is a per-channel lookup table (light level and tint) plus, where the weather
has them, layers precomputed once per camera and placed per frame at a random offset:
rain streaks, specular spots on a wet road, a low sun's glare on the road (the paper's
failure case: an encoder read it as obstacles), fog that thickens with distance from the
camera, headlights at night. Per-frame work is a few saturating OpenCV ops.
"""

from __future__ import annotations

import cv2
import numpy as np

from ia_bench.camera.spec import CameraSpec
from ia_bench.vocab import SemanticClass as C

PAD = 32  # layers are this much larger than the image, to be cut at a random offset
CUTS = 4096  # random cuts drawn per episode (then cycled)
FOG_RGB = (196, 198, 204)


def _lut(gain, offset=(0, 0, 0)) -> np.ndarray:
    levels = np.arange(256, dtype=np.float64)[:, None]
    return np.clip(levels * np.array(gain) + np.array(offset), 0, 255).astype(np.uint8).reshape(256, 1, 3)


LUTS = {
    "clear": None,
    "overcast": _lut((0.78, 0.8, 0.84), (22, 22, 26)),
    "wet_road": _lut((0.8, 0.82, 0.86), (10, 10, 14)),
    "rain": _lut((0.62, 0.64, 0.7), (18, 18, 24)),
    "fog": _lut((0.9, 0.9, 0.92), (10, 10, 12)),
    "dusk": _lut((0.72, 0.56, 0.5), (6, 0, 4)),
    "night": _lut((0.2, 0.22, 0.32)),
    "low_sun": _lut((1.05, 0.98, 0.85), (12, 8, 0)),
}
NOISE_GAIN = {"rain": 1.6, "night": 1.8, "dusk": 1.2}


class Weather:
    def __init__(self, spec: CameraSpec, px_per_m: float, centre: np.ndarray):
        self.choices = spec.weather_choices
        n = spec.resolution
        big = n + PAD
        assets = np.random.default_rng(12345)  # fixed layers; which part is used is drawn per frame
        sigma = max(spec.noise, 1e-3)
        self.noise = [np.abs(assets.normal(0, sigma, (big, big, 3))).clip(0, 255).astype(np.uint8) for _ in range(8)]
        rows, cols = np.mgrid[0:n, 0:n].astype(np.float64)
        ahead, right = (centre[1] - rows) / px_per_m, (cols - centre[0]) / px_per_m  # metres from the camera
        distance = np.hypot(ahead, right)
        self.fog_weight = (1.0 - np.exp(-distance / 22.0)).astype(np.float32)
        self.clear_weight = (1.0 - self.fog_weight).astype(np.float32)
        self.fog = np.empty((n, n, 3), np.uint8)
        self.fog[:] = FOG_RGB
        cone = (
            np.exp(-((np.arctan2(right, np.maximum(ahead, 1e-3)) / 0.45) ** 2)) * np.exp(-distance / 28.0) * (ahead > 0)
        )
        self.headlights = (cone[..., None] * np.array([150, 140, 110])).astype(np.uint8)
        self.rain = [self._streaks(assets, big) for _ in range(4)]
        self.spots = [
            self._blobs(assets, big, count=max(4, n // 12), radius=max(1, n // 40), level=70) for _ in range(4)
        ]
        g = np.exp(-(((cols - centre[0]) / (0.22 * n)) ** 2 + ((rows - 0.45 * n) / (0.16 * n)) ** 2))
        glare = np.zeros((big, big), np.float64)
        glare[PAD // 2 : PAD // 2 + n, PAD // 2 : PAD // 2 + n] = g
        self.glare = (glare[..., None] * np.array([250, 235, 200])).astype(np.uint8)
        self.begin(np.random.default_rng(0))

    @staticmethod
    def _streaks(rng, big) -> np.ndarray:
        layer = np.zeros((big, big, 3), np.uint8)
        for _ in range(big // 3):
            x, y = rng.integers(0, big, 2)
            length = int(rng.integers(big // 20 + 2, big // 8 + 3))
            cv2.line(layer, (int(x), int(y)), (int(x + length // 4), int(y + length)), (70, 70, 80), 1, cv2.LINE_8)
        return layer

    @staticmethod
    def _blobs(rng, big, count, radius, level) -> np.ndarray:
        layer = np.zeros((big, big, 3), np.uint8)
        for _ in range(count):
            x, y = rng.integers(0, big, 2)
            cv2.circle(layer, (int(x), int(y)), int(radius * rng.uniform(1, 3)), (level, level, level), -1)
        return cv2.GaussianBlur(layer, (0, 0), max(1.0, radius))

    def begin(self, rng: np.random.Generator) -> str:
        """Draw the episode's weather and the sequence of layer cuts its frames will use."""
        self.name = self.choices[int(rng.integers(len(self.choices)))]
        self._cuts = rng.integers(0, PAD, (CUTS, 3))  # (layer, row, column) per cut, cycled
        self._next = 0
        return self.name

    def _cut(self, layers: list[np.ndarray], n: int) -> np.ndarray:
        k, i, j = self._cuts[self._next % CUTS]
        self._next += 1
        return layers[k % len(layers)][i : i + n, j : j + n]

    def apply(self, rgb: np.ndarray, labels: np.ndarray) -> None:
        """Turn the clear-day frame ``rgb`` (in place) into this weather's; ``labels`` are read only."""
        n, name = rgb.shape[0], self.name
        if LUTS[name] is not None:
            cv2.LUT(rgb, LUTS[name], dst=rgb)
        if name in ("wet_road", "low_sun"):
            road = cv2.bitwise_or((labels == C.ROAD).view(np.uint8), (labels == C.ROAD_MARKING).view(np.uint8))
            if name == "wet_road":
                cv2.subtract(rgb, (30, 30, 30, 0), dst=rgb, mask=road)
                cv2.add(rgb, self._cut(self.spots, n), dst=rgb, mask=road)
            else:
                cv2.add(rgb, self._cut([self.glare], n), dst=rgb, mask=road)
        elif name == "rain":
            cv2.add(rgb, self._cut(self.rain, n), dst=rgb)
        elif name == "fog":
            rgb[:] = cv2.blendLinear(rgb, self.fog, self.clear_weight, self.fog_weight)
        elif name == "night":
            cv2.add(rgb, self.headlights, dst=rgb)
        gain = NOISE_GAIN.get(name, 1.0)
        for sign in (cv2.add, cv2.subtract):
            noise = self._cut(self.noise, n)
            sign(rgb, noise if gain == 1.0 else cv2.convertScaleAbs(noise, alpha=gain), dst=rgb)
