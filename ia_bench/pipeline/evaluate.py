"""The evaluate stage: the test protocol for each asked policy, logged to MLflow.

Per policy (``evaluate.policies``: ``agent``, ``autopilot``, ``random``) and suite (the town's,
and with ``evaluate.highway`` town04's loop for Osc.): the per-episode records as a CSV
artifact (``eval/<policy>-<suite>.csv``) and the aggregate as metrics ``<policy>_<metric>``
(``highway_<policy>_<metric>`` on the loop). With ``evaluate.curves``, every snapshot's bag is
evaluated too: the metric series ``curve_<metric>`` over actor steps, the data of Figure 7;
with ``evaluate.curve_at``, only the bags at those fractions of ``rl.steps`` (the stability study's
half and end of training).

Each (policy, protocol) pair's records are a cache entry (``evaluation/<key>``): a rerun, or
another job evaluating the same agent on the same protocol, reads them instead of driving.
"""

from __future__ import annotations

import hashlib
import json
import math
import shutil
import sys
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import mlflow
import pandas as pd
from omegaconf import DictConfig, OmegaConf

from ia_bench import sealed
from ia_bench.camera.spec import WEATHER_SETS, CameraSpec
from ia_bench.config import ConfigError
from ia_bench.env import OBSERVATION_OPTIONS, EnvSpec
from ia_bench.evaluation.benchmark import CAUSES, BenchmarkTask, benchmark_tasks, success_metrics
from ia_bench.evaluation.metrics import MANOEUVRES, aggregate
from ia_bench.evaluation.policies import POLICIES, PolicySpec, bag_members
from ia_bench.evaluation.protocol import Protocol, evaluate
from ia_bench.evaluation.suites import Suite, load_suite
from ia_bench.pipeline import cache, termination, tracking
from ia_bench.rl.actions import ActionSet
from ia_bench.rl.snapshots import load_config, snapshot_path, snapshot_steps, snapshot_wall_s
from ia_bench.sim.spec import TownSpec, TrafficSpec, WorldSpec, town_spec
from ia_bench.sim.town import build_town
from ia_bench.vocab import CAMERA_TORSOS

HIGHWAY_SUITE = "town04_highway"
PARTIAL = "records.partial"  # a killed evaluation's records so far, one JSON line each with its sha256
URBAN = "{policy}_{metric}"  # the names of the town's suite's metrics (EvaluationPlan.protocols' key)
HIGHWAY = "highway_{policy}_{metric}"  # ...and of the highway loop's
REPORTED = ("inters_pct", "tl_pct", "ped_pct", "osc_deg", "distance_m")
BENCHMARK_REPORTED = ("success_pct", *(f"{cause}_pct" for cause in CAUSES), "red_light_pct")


@dataclass(frozen=True)
class EvaluationPlan:
    policies: tuple[PolicySpec, ...]
    protocols: dict[str, Protocol]  # its metrics' names (URBAN, HIGHWAY, a benchmark task's) -> protocol
    curves: Protocol | None  # every snapshot's bag on this protocol, or None
    curve_at: tuple[float, ...] | None  # the curves' points as fractions of rl.steps; None: every snapshot
    cache: Path  # the cache root: evaluation/<key> holds each (policy, protocol)'s records
    # world options of the agent's training unlike this job's
    agent_trained_under: dict[str, str] = field(default_factory=dict)


def plan_evaluation(cfg: DictConfig, agent_folder: Path, trained_env: EnvSpec | None) -> EvaluationPlan:
    """Validate ``evaluate`` (policies, suites, agent) before any work. The agent is the job's
    own (``agent_folder``; ``trained_env`` its training env where this job trains it) or
    ``evaluate.agent``."""
    e = cfg.evaluate
    kinds = list(e.policies)
    if not kinds or any(k not in POLICIES for k in kinds):
        raise ConfigError(f"evaluate.policies: {kinds}; choose among {list(POLICIES)}")
    agent = Path(e.agent) if e.agent else agent_folder
    trained_before = trained_env is None or bool(e.agent)  # the agent is on disk already, not trained by this job
    job_world = OmegaConf.to_container(cfg.world, resolve=True)
    agent_env, trained_under = None, {}
    if "agent" in kinds and trained_before:
        if not (agent / "config.json").is_file():
            raise ConfigError(
                f"evaluate: no trained agent in {agent}; add 'train' to stages or set evaluate.agent to an agent folder"
            )
        agent_env = load_config(agent).env
        trained_under = trained_otherwise(agent_env.world, WorldSpec.from_dict(job_world))
    elif "agent" in kinds:
        agent_env = trained_env
    scenarios = None if e.scenarios == "all" else tuple(int(i) for i in e.scenarios)
    world = {**job_world, "mode": "eval"}
    if e.timeout_s is not None:
        if float(e.timeout_s) <= 0:
            raise ConfigError(f"evaluate.timeout_s: must be > 0 simulated seconds, got {e.timeout_s}")
        world["eval_timeout_s"] = float(e.timeout_s)
    # the agent's eyes and, for an oracle, its ground truth (noise and all); the job's camera without an agent
    eyes = EnvSpec(
        TownSpec.from_dict(OmegaConf.to_container(cfg.town, resolve=True)),  # each protocol's suite sets its own
        TrafficSpec.from_dict(OmegaConf.to_container(cfg.traffic, resolve=True)),
        WorldSpec.from_dict(world),
        CameraSpec.from_dict(OmegaConf.to_container(cfg.camera, resolve=True)),
    )
    if agent_env is not None:
        eyes = replace(eyes, camera=agent_env.camera, **{k: getattr(agent_env, k) for k in OBSERVATION_OPTIONS})
    backend = "ray" if cfg.apex.backend == "ray" else "processes"  # apex=ray: the episodes as Ray actors' tasks too

    weathers = str(e.weathers)
    if weathers not in WEATHER_SETS:
        raise ConfigError(f"evaluate.weathers: {weathers!r}; one of {sorted(WEATHER_SETS)}")

    def protocol(suite: Suite, indices, runs: int, task: BenchmarkTask | None = None) -> Protocol:
        env = replace(eyes, town=town_spec(suite.town), camera=replace(eyes.camera, weathers=weathers))
        if task is not None:
            env = replace(env, town=task.town, traffic=task.traffic)
        if suite.goal_directed:  # its routes' own timeouts end its episodes (capped by evaluate.timeout_s)
            if e.timeout_s is not None:
                suite = replace(suite, time_limits_s=tuple(min(t, float(e.timeout_s)) for t in suite.time_limits_s))
            env = replace(env, world=replace(env.world, eval_timeout_s=max(suite.time_limits_s) + 1.0))
        return Protocol(
            suite,
            env,
            runs,
            indices,
            int(cfg.seed),
            int(e.workers),
            float(e.video_s),
            backend,
            cfg.apex.ray_address,
            e.episodes_per_worker,
        )

    urban = _suite(str(e.suite) if e.suite else str(cfg.town.name))
    if e.benchmark:  # the CARLA benchmark's tasks instead of the town's suite
        town = str(e.benchmark_town or cfg.town.name)
        tasks = benchmark_tasks(str(e.benchmark), town, eyes.traffic)
        runs = int(e.benchmark_runs)
        protocols = {
            f"{{policy}}_{e.benchmark}_{name}_{{metric}}": protocol(t.suite, scenarios, runs, t)
            for name, t in tasks.items()
        }
    else:
        protocols = {URBAN: protocol(urban, scenarios, int(e.runs))}
    if e.highway:
        protocols[HIGHWAY] = protocol(_suite(HIGHWAY_SUITE), None, int(e.runs))
    for p in protocols.values():
        p.episodes()  # index and runs checks
    actions = ActionSet.from_dict(OmegaConf.to_container(cfg.actions, resolve=True))
    policies = tuple(
        PolicySpec(
            k,
            str(agent) if k == "agent" else None,
            e.step if k == "agent" else None,
            str(e.bagging),
            actions,
            noisy=k == "agent" and bool(e.noisy),
        )
        for k in kinds
    )
    if "agent" in kinds and e.step is not None:
        if trained_before:
            bag_members(agent, e.step, str(e.bagging))  # an existing agent: its snapshots, now
        elif e.step > cfg.rl.steps:  # this job's agent: its snapshots once trained (evaluate_stage)
            raise ConfigError(f"evaluate.step: {e.step} is past the training's end (rl.steps={cfg.rl.steps})")
    curves = None
    if e.curves:
        if "agent" not in kinds:
            raise ConfigError("evaluate.curves: needs the agent among evaluate.policies")
        curves = replace(protocol(urban, scenarios, int(e.curve_runs)), video_s=0.0)
    curve_at = None if e.curve_at is None else _fractions(e.curve_at)
    if curve_at is not None and not e.curves:
        raise ConfigError("evaluate.curve_at: the points of the curves; set evaluate.curves=true too")
    if curve_at is not None and "agent" in kinds and not trained_before:  # this job's snapshots, before its training
        early = [f for f in curve_at if round(f * cfg.rl.steps) < cfg.rl.snapshot_every]
        if early:
            raise ConfigError(
                f"evaluate.curve_at: {early} x rl.steps={cfg.rl.steps} is before the first snapshot "
                f"(rl.snapshot_every={cfg.rl.snapshot_every})"
            )
    return EvaluationPlan(policies, protocols, curves, curve_at, cache.cache_root(cfg.cache_dir), trained_under)


def _fractions(values) -> tuple[float, ...]:
    """``evaluate.curve_at``: a non-empty list of fractions of rl.steps in (0, 1]."""
    try:
        fractions = tuple(float(v) for v in values)
    except (TypeError, ValueError):
        fractions = ()
    if not fractions or not all(0.0 < f <= 1.0 for f in fractions):
        raise ConfigError(
            f"evaluate.curve_at: a list of fractions of rl.steps in (0, 1], e.g. [0.5, 1.0]; got {values!r}"
        )
    return fractions


def trained_otherwise(trained: WorldSpec, job: WorldSpec) -> dict[str, str]:
    """``world.<option>``: the agent's value, for the world options (the reward's included) an
    agent was trained under that differ from this job's; not the mode nor the time limits,
    which evaluation sets."""

    def flat(world: WorldSpec) -> dict[str, object]:
        return {
            k: v
            for k, v in tracking.flatten(asdict(world), "world.").items()
            if k not in ("world.mode", "world.eval_timeout_s")
        }

    ours = flat(job)
    return {k: str(v) for k, v in flat(trained).items() if ours.get(k) != v}


def _suite(name: str) -> Suite:
    suite = load_suite(name)
    suite.validate(build_town(town_spec(suite.town)), f"evaluate.suite {name!r}")
    return suite


def evaluate_stage(plan: EvaluationPlan) -> dict[str, float]:
    for policy in plan.policies:
        if policy.kind == "agent":
            # a missing snapshot: a clear error before any episode
            bag_members(Path(policy.agent), policy.step, policy.bagging)
    metrics: dict[str, float] = {}
    if plan.agent_trained_under:  # said in the run and on its rows: no table mixes agents of other rewards silently
        mlflow.set_tags({f"agent_trained.{k}": v for k, v in plan.agent_trained_under.items()})
        said = ", ".join(f"{k}={v}" for k, v in plan.agent_trained_under.items())
        print(
            f"ia_bench: evaluate: the agent was trained under {said}, unlike this job's config",
            file=sys.stderr,
            flush=True,
        )
    for policy in plan.policies:
        for template, protocol in plan.protocols.items():
            name = f"{policy.kind}-{protocol.suite.name}"
            records, video = cached_evaluation(
                policy, protocol if policy.kind == "agent" else blind(protocol), name, plan.cache
            )
            mlflow.log_text(records.to_csv(index=False), f"eval/{name}.csv")
            if video is not None:
                mlflow.log_artifact(str(video), "eval")
            suite = protocol.suite
            scores = success_metrics(records) if suite.goal_directed else aggregate(records, suite)
            metrics.update({template.format(policy=policy.kind, metric=k): v for k, v in scores.items()})
            mlflow.set_tag(f"eval_suite_{suite.name}", f"v{suite.version}")
            _print_row(name, scores, plan.agent_trained_under if policy.kind == "agent" else {})
    mlflow.log_metrics(metrics)
    if plan.curves is not None:
        agent = plan.policies[[p.kind for p in plan.policies].index("agent")]
        _curves(agent, plan.curves, curve_steps(Path(agent.agent), plan.curve_at), plan.cache)
    return metrics


def blind(protocol: Protocol) -> Protocol:
    """The protocol for a reference row (the autopilot and random policies read no
    observation): none of an agent's observation options, no frames drawn. What they drive
    does not depend on those (the camera draws its weather and viewpoint all the same), so
    every agent of one protocol shares their rows."""
    return replace(
        protocol, env=replace(protocol.env, affordance_state=False, affordance_noise=(0.0, 0.0), pixels=False)
    )


def evaluation_key(policy: PolicySpec, protocol: Protocol) -> dict:
    """What fixes a policy's records on a protocol: the policy (an agent by its cache key and
    the snapshot its bag ends at), the suite's content, the env, the runs, the seed and the
    film; not the workers, how many episodes each drives at once, nor where they run (each
    episode is seeded on its own)."""
    protocol = replace(protocol, workers=0, backend="", ray_address=None)
    if policy.kind == "agent":
        agent = Path(policy.agent)
        policy = replace(policy, agent=agent.name, step=policy.step or snapshot_steps(agent)[-1])
    else:  # the same records with or without frames (see blind)
        protocol = replace(protocol, env=replace(protocol.env, pixels=True))
    key = {
        "policy": asdict(policy),
        "protocol": {**asdict(protocol), "suite": protocol.suite.key(), "env": protocol.env.key()},
    }
    del key["protocol"]["episodes_per_worker"]  # how the episodes are dealt, as the workers: the same records
    if not policy.noisy:  # the greedy evaluations' key as it was before the option
        del key["policy"]["noisy"]
    return key


def reads_pixels(policy: PolicySpec, protocol: Protocol) -> bool:
    """Whether what the camera draws shapes the records: a film, or an agent that sees, whose
    cache key alone would not change with the camera."""
    return protocol.video_s > 0 or (policy.kind == "agent" and load_config(Path(policy.agent)).torso in CAMERA_TORSOS)


def cached_evaluation(
    policy: PolicySpec, protocol: Protocol, name: str, root: Path
) -> tuple[pd.DataFrame, Path | None]:
    """The records (and film) of ``policy`` on ``protocol``, from the cache or evaluated into it.
    Each episode's record is kept as it comes in (``records.partial``): a killed evaluation
    resumes at the episodes it had not driven. The records file appears last, sealed (an atomic
    rename, a digest checked on every read): a corrupt one is an error naming it."""
    folder = (
        root / "evaluation" / cache.world_key(evaluation_key(policy, protocol), rendered=reads_pixels(policy, protocol))
    )
    records, video, partial = folder / "records.csv", folder / f"{name}.mp4", folder / PARTIAL
    with cache.locked(folder):
        done = _driven(partial) if protocol.video_s == 0 else []  # a film is of the first episode: filmed again
        cache.announce("evaluate", folder, records.is_file(), bool(done))
        if records.is_file():
            return pd.read_csv(sealed.verify(records)), video if video.is_file() else None
        with open(partial, "w") as kept:  # the verified records again, without a line the kill cut short

            def keep(record: dict, check: bool = True) -> None:
                line = json.dumps(record)  # the record's field order: the table's columns
                kept.write(f"{hashlib.sha256(line.encode()).hexdigest()}\t{line}\n")
                kept.flush()
                if check:
                    termination.check()  # a dropped SIGTERM ends it at the next episode, its records kept

            for record in done:
                keep(record, check=False)
            table, film = evaluate(policy, protocol, name, after_episode=keep, done=done)
        if film is not None:
            shutil.move(film, video)
        sealed.write(records, lambda tmp: table.to_csv(tmp, index=False))
        partial.unlink()
    return table, video if film is not None else None


def _driven(partial: Path) -> list[dict]:
    """The records a killed evaluation kept, one per line with its sha256: a line cut short by
    the kill, or changed since, fails its digest and is driven again."""
    if not partial.is_file():
        return []
    kept = []
    for line in partial.read_text().splitlines():
        digest, _, record = line.partition("\t")
        if hashlib.sha256(record.encode()).hexdigest() == digest:
            kept.append(json.loads(record))
    return kept


def curve_steps(folder: Path, fractions: tuple[float, ...] | None) -> list[int]:
    """The snapshots whose bags make an agent's curves: every one, or for each fraction f the
    last at or before f x its rl.steps, the point the report reads at f."""
    steps = snapshot_steps(folder)
    if fractions is None:
        return steps
    total = load_config(folder).agent.steps
    wanted = set()
    for f in fractions:
        step = round(f * total)
        before = [s for s in steps if s <= step]
        if not before:
            raise ConfigError(
                f"evaluate.curve_at: {f} x rl.steps={total} is step {step}, "
                f"before the agent's first snapshot ({steps[0]})"
            )
        wanted.add(before[-1])
    return sorted(wanted)


def _curves(agent: PolicySpec, protocol: Protocol, steps: list[int], root: Path) -> None:
    """The bags ending at ``steps`` on the protocol: ``curve_<metric>`` at each actor step, and
    ``curve_rl_wall_s``, the seconds the train loop had run by then, where the snapshot knows."""
    for step in steps:
        records, _ = cached_evaluation(replace(agent, step=step), protocol, f"curve@{step}", root)
        result = aggregate(records)
        curve = {k: result[k] for k in REPORTED}
        wall_s = snapshot_wall_s(snapshot_path(Path(agent.agent), step))
        if wall_s is not None:
            curve[tracking.RL_WALL] = wall_s
        mlflow.log_metrics({f"{tracking.CURVE}{k}": v for k, v in curve.items()}, step=step)


def _print_row(name: str, scores: dict[str, float], trained_under: dict[str, str]) -> None:
    shown = BENCHMARK_REPORTED if "success_pct" in scores else REPORTED
    row = "  ".join(f"{k} {scores[k]:.1f}" if not math.isnan(scores[k]) else f"{k} none met" for k in shown)
    kinds = [k for k in MANOEUVRES if scores.get(f"inters_{k}_attempted")]
    if kinds:  # an urban suite: where the crossings fail
        row += (
            "  (Inters. by turn: "
            + ", ".join(f"{k} {scores[f'inters_{k}_pct']:.1f}% of {scores[f'inters_{k}_attempted']:.0f}" for k in kinds)
            + ")"
        )
    if trained_under:
        row += "  [trained under " + ", ".join(f"{k}={v}" for k, v in trained_under.items()) + "]"
    print(f"{name:>28}: {row}", flush=True)
