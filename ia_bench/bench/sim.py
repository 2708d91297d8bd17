"""The world's policy steps/s against highway-env's own traffic on the same road network.

Ours: the town preset with its background vehicles and pedestrians, lights, the ego driven
by the autopilot, 0.1 s per policy step; the time in ``World.step`` alone and with the
autopilot's decision. Baseline: highway-env's ``Road`` stepping as many ``IDMVehicle``s on
the same ``RoadNetwork`` with the same 0.1 s tick (no pedestrians, no lights). Each figure
is the median of ``--repeats`` runs; one process, one core.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from highway_env.road.road import Road
from highway_env.vehicle.behavior import IDMVehicle
from tqdm import tqdm

from ia_bench.sim.autopilot import Autopilot
from ia_bench.sim.town import LaneKind
from ia_bench.sim.world import World


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--town", default="town05")
    parser.add_argument("--traffic", default="default")
    parser.add_argument("--steps", type=int, default=3000, help="policy steps of our world per repeat")
    parser.add_argument("--baseline-steps", type=int, default=100, help="highway-env ticks per repeat (about 10/s)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)


def ours(world: World, steps: int, seed: int) -> tuple[float, float]:
    """(world steps/s, steps/s with the autopilot deciding)."""
    rng = np.random.default_rng(seed)
    world.reset(rng)
    pilot = Autopilot(world)
    in_world = 0.0
    start = time.perf_counter()
    for _ in tqdm(range(steps), desc="ours", unit="step", leave=False):
        action = pilot()
        t0 = time.perf_counter()
        result = world.step(*action)
        in_world += time.perf_counter() - t0
        if result.terminated or result.truncated:
            world.reset(rng)
            pilot = Autopilot(world)
    total = time.perf_counter() - start
    return steps / in_world, steps / total


def highway_env_baseline(world: World, vehicles: int, steps: int, seed: int) -> float:
    """Ticks/s of highway-env's Road with ``vehicles`` IDMVehicles on the town's network."""
    town = world.town
    rng = np.random.default_rng(seed)
    road = Road(network=town.network, np_random=np.random.RandomState(seed))
    roads = [lane for lane in town.lanes if lane.kind != LaneKind.CONNECTOR]
    for _ in range(vehicles):
        lane = roads[rng.integers(len(roads))]
        s = rng.uniform(5.0, town.table.length[lane.index] - 5.0)
        road.vehicles.append(IDMVehicle.make_on_lane(road, lane.key, s, speed=8.0))
    start = time.perf_counter()
    for _ in tqdm(range(steps), desc="highway-env", unit="tick", leave=False):
        road.act()
        road.step(world.spec.dt)
    return steps / (time.perf_counter() - start)


def run(args: argparse.Namespace) -> None:
    world = World(args.town, args.traffic, {"mode": "train"})
    n_vehicles, n_pedestrians = world.traffic_spec.vehicles, world.traffic_spec.pedestrians
    print(
        f"town {args.town}: {len(world.town.lanes)} lanes, {len(world.town.approaches)} signalised approaches, "
        f"{n_vehicles} vehicles, {n_pedestrians} pedestrians, dt {world.spec.dt} s"
    )
    world_rates, pilot_rates, base_rates = [], [], []
    for r in range(args.repeats):
        w_rate, p_rate = ours(world, args.steps, args.seed + r)
        world_rates.append(w_rate)
        pilot_rates.append(p_rate)
        base_rates.append(highway_env_baseline(world, n_vehicles, args.baseline_steps, args.seed + r))
    w, p, b = (statistics.median(x) for x in (world_rates, pilot_rates, base_rates))
    print(
        f"ours, World.step:              {w:8.1f} policy steps/s  "
        f"({args.steps} steps = {args.steps * world.spec.dt:.0f} s simulated, median of {args.repeats})"
    )
    print(f"ours, with the autopilot:      {p:8.1f} policy steps/s")
    print(
        f"highway-env Road + IDMVehicle: {b:8.1f} ticks/s         "
        f"({args.baseline_steps} ticks of {world.spec.dt} s, median of {args.repeats})"
    )
    print(f"ratio (World.step / highway-env): {w / b:.0f}x;  with the autopilot: {p / b:.0f}x")
