"""``python -m ia_bench.camera.samples``: sample frames (RGB | labels) as PNG, to look at.

Drives the autopilot a while in a US and an EU town, up to a traffic light, and saves the
288x288 view and its labels side by side (``<town>_<weather>.png``) under ``--out``: every
weather preset once, half of them in each town.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from ia_bench.camera.renderer import Camera
from ia_bench.camera.spec import CameraSpec
from ia_bench.sim.autopilot import Autopilot
from ia_bench.sim.world import World
from ia_bench.vocab import SemanticClass as C

LABEL_RGB = {
    C.MOVING_OBSTACLE: (230, 40, 200),
    C.TRAFFIC_LIGHT: (250, 230, 0),
    C.ROAD_MARKING: (255, 255, 255),
    C.ROAD: (110, 110, 110),
    C.SIDEWALK: (200, 160, 120),
    C.BACKGROUND: (20, 70, 20),
}


def colour_labels(labels: np.ndarray) -> np.ndarray:
    """Labels (H, W) to a viewable RGB image, one colour per semantic class."""
    palette = np.array([LABEL_RGB[c] for c in C], np.uint8)
    return palette[labels]


SAMPLES = {"town05": ("clear", "rain", "fog", "low_sun"), "town02": ("overcast", "wet_road", "dusk", "night")}


def save_samples(out: Path, steps: int = 250, seed: int = 0) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for town, weathers in SAMPLES.items():
        world = World(town, "default", {"mode": "eval"})
        world.reset(np.random.default_rng(seed))
        pilot = Autopilot(world)
        for _ in range(steps):  # until near a light, with traffic around
            world.step(*pilot())
            app, gap = world.light_ahead()
            if _ > 60 and app >= 0 and 8.0 < gap < 25.0:
                break
        camera = Camera(world, CameraSpec(resolution=288, weathers="all"))
        camera.begin_episode(np.random.default_rng(seed))
        for weather in weathers:
            camera.weather.name = weather
            rgb, labels = camera.render()
            path = out / f"{town}_{weather}.png"
            cv2.imwrite(str(path), cv2.cvtColor(np.hstack([rgb, colour_labels(labels)]), cv2.COLOR_RGB2BGR))
            written.append(path)
    return written


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m ia_bench.camera.samples", description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("reports/samples"))
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    for path in save_samples(args.out, seed=args.seed):
        print(path)


if __name__ == "__main__":
    main()
