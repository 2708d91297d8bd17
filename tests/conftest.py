"""Shared helpers: small real towns and worlds (no mocks: the real code at a tiny scale)."""

from __future__ import annotations

import contextlib
import os
import signal

import numpy as np
import pytest
import torch

from ia_bench.pipeline import termination
from ia_bench.sim.scenario import Scenario
from ia_bench.sim.spec import TownSpec
from ia_bench.sim.town import build_town
from ia_bench.sim.traffic import Occupant
from ia_bench.sim.world import World


def pytest_configure(config):
    """Under pytest-xdist (``-n``, the default) the cores are shared out between the workers: each
    worker's torch threads, in its process and in the jobs its tests start, are its share, so that
    the workers do not oversubscribe the cores (one thread each on 2 cores)."""
    workers = os.environ.get("PYTEST_XDIST_WORKER_COUNT")
    if workers:
        threads = max(1, (os.cpu_count() or 1) // int(workers))
        os.environ["OMP_NUM_THREADS"] = str(threads)
        torch.set_num_threads(threads)


# Two lanes per direction, US lights, 2x3 grid: every intersection is a T or a corner.
SMALL = {"name": "small", "rows": 2, "cols": 3, "block_length": 80.0, "lanes_per_direction": 2, "light_placement": "us"}
# 3x3 single-lane EU town: the centre intersection has four arms.
CROSS = {"name": "cross", "rows": 3, "cols": 3, "block_length": 80.0, "lanes_per_direction": 1, "light_placement": "eu"}


@pytest.fixture
def sigterm_handler():
    """The job's SIGTERM handler installed; afterwards the signal forgotten and pytest's
    handler back, for the tests that follow in this process."""
    previous = signal.getsignal(signal.SIGTERM)
    termination.install()
    yield
    termination.install()
    signal.signal(signal.SIGTERM, previous)


@pytest.fixture
def sigterm_dropped(sigterm_handler):
    """A SIGTERM received whose exception went nowhere (as when Python drops it in a
    finaliser): only ``termination.check`` still knows."""
    with contextlib.suppress(termination.Terminated):
        os.kill(os.getpid(), signal.SIGTERM)


@pytest.fixture(scope="session")
def small_town():
    return build_town(TownSpec.from_dict(SMALL))


@pytest.fixture(scope="session")
def cross_town():
    return build_town(TownSpec.from_dict(CROSS))


def empty_world(town=CROSS, mode="train", **world) -> World:
    """A world with no background vehicles or pedestrians."""
    return World(town, {"vehicles": 0, "pedestrians": 0}, {"mode": mode, **world})


def start_on(world: World, start: str = "r1c0:E", lane: int = 0, s: float = 10.0, orders=("straight",), seed: int = 0):
    return world.reset(
        np.random.default_rng(seed), Scenario.from_dict({"start": start, "lane": lane, "s": s, "orders": list(orders)})
    )


def force_light(lights, approach: int, green: bool) -> None:
    """Shift ``approach``'s controller so that it is green (or red) for the next ~12 s."""
    phase = 0.0 if green else lights.green + lights.yellow + 0.5
    lights.offset[approach] = phase + lights.slot_start[approach] - lights.time
    lights.update(lights.time)


def far_ego(town) -> Occupant:
    """An ego parked far from everything, for traffic-only tests."""
    lane = int(town.road_lanes()[-1])
    return Occupant(
        np.array([lane]),
        np.array([0.0]),
        4.6,
        0.0,
        np.full(4, lane),
        np.array([0.0, 1e6, 1e6, 1e6]),
        np.array([1e5, 1e5]),
        80.0,
    )
