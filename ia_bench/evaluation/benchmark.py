"""The CARLA benchmark's goal-directed tasks on our towns: CoRL2017 (Dosovitskiy et al. 2017)
and NoCrash (Codevilla et al. 2019), with the rules of LBC's CARLA 0.9.6 port, which the paper's
Table 4 used.

A task drives each of its 25 routes (a start, its intersection orders and a goal on the road
they end on) in a traffic density. Success is ending within 5 m of the goal
(``GOAL_RADIUS_M``) before the route's timeout, (route km / 5 km/h) x 3600 s + 20 s; on NoCrash
any collision fails the episode too. The benchmark's evaluation has no pedestrians sent
across the road ahead (the paper's protocol has): its pedestrians are the town's. Its lights
cycle as CARLA's (``CARLA_LIGHTS``): the 5 km/h timeout was set for those, and under ours (a
76 s cycle, red up to 58 s) the autopilot ran out of time.

The routes are versioned files, ``conf/benchmarks/<town>.yaml``, one set per route kind:
``python -m ia_bench.evaluation.benchmark [TOWN ...]`` draws them (seed 0); the files, not the
generator, are the reference. The densities' counts are the published ones for CARLA's Town01
(our ``town01``) and Town02 (``town02``), scaled by our road length over CARLA's.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from ia_bench.config import ConfigError, conf_dir
from ia_bench.evaluation.suites import Suite
from ia_bench.sim.scenario import Scenario, random_scenario
from ia_bench.sim.spec import TownSpec, TrafficSpec, town_spec
from ia_bench.sim.town import LaneKind, Town, build_town
from ia_bench.vocab import Manoeuvre

ROUTES = 25  # per route kind, as both benchmarks
TIMEOUT_SPEED_KMH = 5.0  # LBC's timeout: the route at this mean speed...
TIMEOUT_MARGIN_S = 20.0  # ...plus this


@dataclass(frozen=True)
class RouteKind:
    """What a route set's routes are: how many intersection orders, how many of them turns."""

    orders: tuple[int, int]  # inclusive range
    turns: tuple[int, int]

    def accepts(self, orders: tuple[Manoeuvre, ...]) -> bool:
        turns = sum(o != Manoeuvre.STRAIGHT for o in orders)
        return self.orders[0] <= len(orders) <= self.orders[1] and self.turns[0] <= turns <= self.turns[1]


ROUTE_KINDS = {
    "straight": RouteKind((1, 2), (0, 0)),  # CoRL2017's Straight: no turn
    "one_turn": RouteKind((1, 2), (1, 1)),
    "navigation": RouteKind((4, 6), (1, 6)),  # any route, across the town
    "nocrash": RouteKind((4, 6), (1, 6)),  # NoCrash's own routes, of the Navigation kind
}


@dataclass(frozen=True)
class Task:
    routes: str  # a ROUTE_KINDS set
    density: str  # a DENSITIES key
    collision_fails: bool = False


BENCHMARKS = {
    "corl2017": {
        "straight": Task("straight", "empty"),
        "one_turn": Task("one_turn", "empty"),
        "navigation": Task("navigation", "empty"),
        "navigation_dynamic": Task("navigation", "regular"),
    },
    "nocrash": {
        "empty": Task("nocrash", "empty", collision_fails=True),
        "regular": Task("nocrash", "regular", collision_fails=True),
        "dense": Task("nocrash", "dense", collision_fails=True),
    },
}
# The published (vehicles, pedestrians) per density in CARLA's towns (LBC's suites; CoRL2017's
# Nav. dynamic is NoCrash's Regular), and their drivable road length (the CARLA paper's).
DENSITIES = {
    "empty": {"Town01": (0, 0), "Town02": (0, 0)},
    "regular": {"Town01": (20, 50), "Town02": (15, 50)},
    "dense": {"Town01": (100, 250), "Town02": (70, 150)},
}
CARLA_ROAD_KM = {"Town01": 2.9, "Town02": 1.4}
# CARLA's lights (0.9.x defaults): green 10 s, yellow 3 s, red 2 s, a junction's arms in turn.
CARLA_LIGHTS = {"green_s": 10.0, "yellow_s": 3.0, "all_red_s": 2.0, "junction_slots": "arms"}
CARLA_TWIN = {"town01": "Town01", "town02": "Town02"}  # our towns with the benchmark, and theirs


def road_length_km(town: Town) -> float:
    """The town's road length (each road once, not each lane), intersections left out."""
    lanes = [lane for lane in town.lanes if lane.kind == LaneKind.ROAD]
    lane_m = float(town.table.length[[lane.index for lane in lanes]].sum())
    return lane_m / (2 * town.spec.lanes_per_direction) / 1000.0


def density_counts(town: Town, density: str) -> tuple[int, int]:
    """(vehicles, pedestrians) of ``density`` in ``town``: CARLA's twin town's, per road km."""
    twin = CARLA_TWIN[town.spec.name]
    scale = road_length_km(town) / CARLA_ROAD_KM[twin]
    vehicles, pedestrians = DENSITIES[density][twin]
    return round(vehicles * scale), round(pedestrians * scale)


def timeout_s(route_m: float) -> float:
    """LBC's timeout for a route of ``route_m`` metres."""
    return route_m / 1000.0 / TIMEOUT_SPEED_KMH * 3600.0 + TIMEOUT_MARGIN_S


def benchmark_path(town: str, folder: Path | None = None) -> Path:
    return (folder or conf_dir() / "benchmarks") / f"{town}.yaml"


def check_benchmark(benchmark: str, town: str, where: str = "evaluate.benchmark") -> None:
    if benchmark not in BENCHMARKS:
        raise ConfigError(f"{where}: no benchmark {benchmark!r}; known: {sorted(BENCHMARKS)}")
    if town not in CARLA_TWIN or not benchmark_path(town).is_file():
        known = sorted(p.stem for p in benchmark_path(town).parent.glob("*.yaml"))
        raise ConfigError(f"{where}: town {town!r} has no benchmark routes (conf/benchmarks/); towns: {known}")


def load_routes(town: Town, folder: Path | None = None) -> tuple[int, dict[str, tuple[Scenario, ...]]]:
    """The town's route sets and their version, each route checked drivable to its goal."""
    path = benchmark_path(town.spec.name, folder)
    data = yaml.safe_load(path.read_text()) or {}
    sets = data.get("routes") or {}
    missing = sorted(set(ROUTE_KINDS) - set(sets))
    if missing:
        raise ConfigError(f"{path}: no route set {missing}")
    routes = {}
    for kind, entries in sets.items():
        where = f"{path}: routes.{kind}"
        routes[kind] = tuple(Scenario.from_dict(e, f"{where}[{i}]") for i, e in enumerate(entries))
        for i, route in enumerate(routes[kind]):
            if route.goal_s is None:
                raise ConfigError(f"{where}[{i}]: no goal_s")
            try:
                route.validate(town)
            except ConfigError as err:
                raise ConfigError(f"{where}[{i}]: {err}") from None
    return int(data.get("version", 1)), routes


@dataclass(frozen=True)
class BenchmarkTask:
    """A task in a town: its routes as a goal-directed suite, the town (its lights CARLA's) and
    the traffic it runs in."""

    name: str
    suite: Suite
    town: TownSpec
    traffic: TrafficSpec


def benchmark_tasks(benchmark: str, town_name: str, traffic: TrafficSpec) -> dict[str, BenchmarkTask]:
    """The benchmark's tasks in the town, ``traffic`` (the job's) at each task's density."""
    check_benchmark(benchmark, town_name)
    town = build_town(town_spec(town_name))
    version, routes = load_routes(town)
    tasks = {}
    for name, task in BENCHMARKS[benchmark].items():
        scenarios = routes[task.routes]
        limits = tuple(round(timeout_s(s.route_length_m(town)), 1) for s in scenarios)
        suite = Suite(
            f"{benchmark}_{name}_{town_name}", town_name, version, scenarios, None, limits, task.collision_fails
        )
        vehicles, pedestrians = density_counts(town, task.density)
        tasks[name] = BenchmarkTask(
            name,
            suite,
            replace(town.spec, **CARLA_LIGHTS),
            replace(traffic, vehicles=vehicles, pedestrians=pedestrians, crossing_ahead=False),
        )
    return tasks


CAUSES = {  # a failed episode's cause: the episode's end (EpisodeRecord.reason) it counts
    "collision": ("collision",),
    "off_road": ("collision_static", "lost_route"),
    "timeout": ("timeout",),
}


def success_metrics(records: pd.DataFrame) -> dict[str, float]:
    """A task's scores: ``success_pct`` (episodes that reached their goal in time), the % of
    episodes that failed by each cause (``<cause>_pct``: collision, off_road, timeout), and
    ``red_light_pct``, the % of episodes that ran a red light (an infraction, not a failure)."""
    if records.empty:
        raise ValueError("no episodes to score")
    reasons = records["reason"]
    metrics = {
        "success_pct": 100.0 * float((reasons == "route_complete").mean()),
        **{f"{cause}_pct": 100.0 * float(reasons.isin(ends).mean()) for cause, ends in CAUSES.items()},
        "red_light_pct": 100.0 * float((records["red_lights"] > 0).mean()),
        "episodes": float(len(records)),
    }
    return metrics


def draw_routes(town: Town, kind: RouteKind, rng: np.random.Generator, count: int = ROUTES) -> list[Scenario]:
    """``count`` distinct routes of ``kind``, each with a goal 30-70% along its last road."""
    routes: list[Scenario] = []
    for _ in range(200 * count):
        scenario = random_scenario(town, rng, int(rng.integers(kind.orders[0], kind.orders[1] + 1)))
        if not kind.accepts(scenario.orders) or any(
            (r.start, r.orders) == (scenario.start, scenario.orders) for r in routes
        ):
            continue
        last = scenario.plan(town).legs[-1]
        goal = round(float(last.s_begin + rng.uniform(0.3, 0.7) * (last.s_end - last.s_begin)), 1)
        routes.append(replace(scenario, goal_s=goal))
        if len(routes) == count:
            return routes
    raise RuntimeError(f"could not draw {count} distinct routes of {kind} in town {town.spec.name}")


def write_routes(town: Town, version: int = 1) -> Path:
    """Draw the town's route sets (seed 0) and write them."""
    rng = np.random.default_rng(0)
    sets = {name: [r.to_dict() for r in draw_routes(town, kind, rng)] for name, kind in ROUTE_KINDS.items()}
    path = benchmark_path(town.spec.name)
    header = (
        f"# The CARLA benchmark's routes in {town.spec.name}: {ROUTES} per kind (ia_bench.evaluation.benchmark).\n"
        "# Generated by `python -m ia_bench.evaluation.benchmark`; bump the version on any change.\n"
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    body = yaml.safe_dump(
        {"town": town.spec.name, "version": version, "routes": sets}, sort_keys=False, default_flow_style=None
    )
    path.write_text(header + body)
    return path


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m ia_bench.evaluation.benchmark", description=__doc__)
    parser.add_argument("towns", nargs="*", default=sorted(CARLA_TWIN))
    for name in parser.parse_args(argv).towns:
        if name not in CARLA_TWIN:
            parser.error(f"town {name!r}: the benchmark's densities are known for {sorted(CARLA_TWIN)}")
        print(write_routes(build_town(town_spec(name))))


if __name__ == "__main__":
    main()
