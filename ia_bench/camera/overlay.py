"""The human view (``render_mode="rgb_array"``): a wider camera with the route, the command,
the light ahead and the speed drawn on it; and episodes written to mp4."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from ia_bench.camera.renderer import Camera
from ia_bench.vocab import LightState

ROUTE_BGR = (0, 220, 255)


class HumanView:
    def __init__(self, camera: Camera, size: int = 384, view_m: float = 70.0):
        spec = replace(camera.spec, resolution=size, view_m=view_m, ego_row=0.3, noise=0.0)
        self.agent_camera = camera
        self.camera = Camera(camera.world, spec)

    def render(self) -> np.ndarray:
        world = self.camera.world
        self.camera.weather.name = self.agent_camera.weather.name
        rgb, _ = self.camera.render()
        position, heading = self.camera.pose()
        route = np.array([world.route.point_ahead(world.s, d)[0] for d in np.arange(0.0, 60.0, 2.0)])
        cv2.polylines(
            rgb, [np.round(self.camera.world_to_pixel(route, position, heading)).astype(np.int32)], False, ROUTE_BGR, 2
        )
        ego = self.camera.world_to_pixel(world.ego.position[None], position, heading)[0]
        cv2.circle(rgb, tuple(int(v) for v in ego), 4, (255, 255, 255), -1)
        app, gap = world.light_ahead()
        light = (
            LightState(int(world.lights.state[app])).name.lower() + f" {gap:.0f} m"
            if app >= 0 and gap >= 0
            else "no light"
        )
        command = world.route.command(world.s, world.spec.command_distance_m).name.lower().replace("_", " ")
        lines = [
            f"{world.ego.speed * 3.6:4.0f} km/h  {command}",
            f"light: {light}",
            f"t {world.t:5.1f} s  {self.camera.weather.name}",
        ]
        for k, text in enumerate(lines):
            cv2.putText(rgb, text, (6, 18 + 18 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA)
            cv2.putText(rgb, text, (6, 18 + 18 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        return rgb


def write_mp4(frames: list[np.ndarray], path: str | Path, fps: int = 10) -> Path:
    """Write RGB frames (H, W, 3) to an mp4 file (for MLflow artifacts)."""
    path = Path(path)
    if not frames:
        raise ValueError("write_mp4: no frames")
    height, width = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    if not writer.isOpened():
        raise RuntimeError(f"write_mp4: OpenCV cannot write {path}")
    for frame in frames:
        writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    writer.release()
    return path
