"""The camera's frames/s (RGB and labels) against highway-env's pygame viewer (offscreen).

Ours: the ``town05`` view with its traffic and pedestrians at 96x96 and 288x288, RGB and
labels, cycling through every weather preset; the world steps between frames, only
rendering is timed.
Baseline: highway-env's ``WorldSurface`` + ``RoadGraphics`` (what its viewer draws) at
288x288 on the same road network and scale, 50 ``IDMVehicle``s, offscreen. Also the env's
steps/s with the camera on at 96x96. Medians of ``--repeats``; one process, one core.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import gymnasium as gym
import numpy as np

import ia_bench
from ia_bench.camera.renderer import Camera
from ia_bench.camera.spec import WEATHERS, CameraSpec
from ia_bench.sim.autopilot import Autopilot
from ia_bench.sim.world import World


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--town", default="town05")
    parser.add_argument("--frames", type=int, default=1000)
    parser.add_argument("--baseline-frames", type=int, default=100)
    parser.add_argument("--env-steps", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=3)


def ours(world: World, resolution: int, frames: int, seed: int) -> float:
    rng = np.random.default_rng(seed)
    world.reset(rng)
    pilot = Autopilot(world)
    camera = Camera(world, CameraSpec(resolution=resolution, weathers="all"))
    camera.begin_episode(rng)
    spent = 0.0
    for k in range(frames):
        camera.weather.name = WEATHERS[k % len(WEATHERS)]
        result = world.step(*pilot())
        if result.terminated or result.truncated:
            world.reset(rng)
            pilot = Autopilot(world)
        t0 = time.perf_counter()
        camera.render()
        spent += time.perf_counter() - t0
    return frames / spent


def highway_env_viewer(world: World, frames: int, size: int, view_m: float, seed: int) -> float:
    os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")  # "dummy" renders black
    import pygame
    from highway_env.road.graphics import RoadGraphics, WorldSurface
    from highway_env.road.road import Road
    from highway_env.vehicle.behavior import IDMVehicle

    from ia_bench.sim.town import LaneKind

    pygame.display.init()
    town, rng = world.town, np.random.default_rng(seed)
    road = Road(network=town.network, np_random=np.random.RandomState(seed))
    roads = [lane for lane in town.lanes if lane.kind != LaneKind.CONNECTOR]
    for _ in range(world.traffic_spec.vehicles):
        lane = roads[rng.integers(len(roads))]
        road.vehicles.append(
            IDMVehicle.make_on_lane(road, lane.key, rng.uniform(5.0, town.table.length[lane.index] - 5.0), speed=8.0)
        )
    surface = WorldSurface((size, size), 0, pygame.Surface((size, size)))
    surface.scaling = size / view_m
    ego = road.vehicles[0]
    start = time.perf_counter()
    for _ in range(frames):
        surface.move_display_window_to(ego.position)
        RoadGraphics.display(road, surface)
        RoadGraphics.display_traffic(road, surface, offscreen=True)
    return frames / (time.perf_counter() - start)


def env_rate(town: str, steps: int, seed: int) -> float:
    env = gym.make(ia_bench.ENV_ID, town=town, camera={"resolution": 96})
    env.reset(seed=seed)
    pilot = Autopilot(env.unwrapped.world)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(np.array(pilot(), np.float32))
        if terminated or truncated:
            env.reset()
            pilot = Autopilot(env.unwrapped.world)
    return steps / (time.perf_counter() - start)


def run(args: argparse.Namespace) -> None:
    world = World(args.town, "default", {"mode": "eval"})
    spec = CameraSpec()
    rates: dict[str, list[float]] = {"ours 96": [], "ours 288": [], "highway-env 288": [], "env 96": []}
    for r in range(args.repeats):
        rates["ours 96"].append(ours(world, 96, args.frames, r))
        rates["ours 288"].append(ours(world, 288, args.frames, r))
        rates["highway-env 288"].append(highway_env_viewer(world, args.baseline_frames, 288, spec.view_m, r))
        rates["env 96"].append(env_rate(args.town, args.env_steps, r))
    m = {k: statistics.median(v) for k, v in rates.items()}
    print(
        f"town {args.town}: {world.traffic_spec.vehicles} vehicles, {world.traffic_spec.pedestrians} pedestrians, "
        f"view {spec.view_m:.0f} m; medians of {args.repeats}"
    )
    print(f"ours, RGB + labels, 96x96:      {m['ours 96']:8.0f} frames/s")
    print(f"ours, RGB + labels, 288x288:    {m['ours 288']:8.0f} frames/s")
    print(f"highway-env viewer, 288x288:    {m['highway-env 288']:8.0f} frames/s (offscreen pygame)")
    print(
        f"ratio at 288 (ours / highway-env): {m['ours 288'] / m['highway-env 288']:.0f}x;  "
        f"at 96 vs its 288: {m['ours 96'] / m['highway-env 288']:.0f}x"
    )
    print(f"env steps/s, camera on at 96x96: {m['env 96']:8.0f}")
