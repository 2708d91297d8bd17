"""The evaluation's cost: snapshot bagging's overhead, and the protocol's episode rate.

For each scale (``--scales mini paper``: the train stage's config at that scale, as
``ia_bench.bench.rl`` composes it), an agent of random weights (3 snapshots, a random frozen
encoder: speed does not depend on the weights) acts on real observations of ``--town``:

* baseline: one snapshot (``bagging=none``): the frozen encoder and one head per step;
* bagged: 3 snapshots (``bagging=q_mean``), sharing the encoder; the overhead is the extra
  time per decision against the baseline (the paper: under 10%), alone and, as the protocol's
  workers now decide, for ``evaluate.episodes_per_worker`` episodes in lockstep (the scale's config).

Then the protocol's env steps/s with the bagged agent driving, and one worker's through as many
episodes, one at a time against in lockstep. Medians of ``--repeats``. The app's overrides apply
to every scale (``python -m ia_bench.bench eval rl.encoder_precision=int8 --scales mini``: the
path an AVX2 CPU's ``auto`` takes, timed on any CPU).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from ia_bench.bench.rl import add_scales_and_overrides, save_random_encoder, scales_and_overrides, stage_config
from ia_bench.env import EnvSpec
from ia_bench.evaluation.episode import run_episode
from ia_bench.evaluation.policies import BAG_SIZE, AgentPolicy
from ia_bench.pipeline.stages import composed_config
from ia_bench.rl.learner import make_network
from ia_bench.rl.snapshots import save_config, save_snapshot


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_scales_and_overrides(parser, "rl.encoder_precision=int8 evaluate.episodes_per_worker=8")
    parser.add_argument("--town", default="town05")
    parser.add_argument("--decisions", type=int, default=100, help="observations timed per repeat, for both policies")
    parser.add_argument("--repeats", type=int, default=3)


def random_agent(folder: Path, scale: str, town: str, overrides: tuple[str, ...] = ()) -> None:
    """An agent folder of 3 random snapshots on a random frozen encoder, at a scale's sizes."""
    encoder = folder / "encoder.pt"
    config = stage_config(scale, town, encoder, overrides)
    config = replace(config, agent=replace(config.agent, snapshot_every=100))
    save_random_encoder(encoder, config)
    save_config(folder, config)
    for k in range(1, BAG_SIZE + 1):
        save_snapshot(folder, k * config.agent.snapshot_every, make_network(config), config)


def observations(env: EnvSpec, count: int) -> list[dict]:
    env = env.make()
    observation, _ = env.reset(seed=0)
    out = []
    for _ in range(count):
        out.append(observation)
        observation = env.step(np.array([0.0, 0.5, 0.0]))[0]
    return out


def paired_seconds(
    single: AgentPolicy, bagged: AgentPolicy, seen: list[dict], together: int = 1
) -> tuple[float, float]:
    """Seconds per decision (the encoder, the heads and the bagging) of both policies over
    ``seen``, each observation timed for one then the other (which goes first alternates), so
    that the machine's drift falls on both alike: timed one after the other, the same policy
    differed by more than the overhead measured. With ``together`` > 1, the observations
    ``together`` at a time, as a worker's episodes in lockstep (``act_together``)."""
    groups = [seen[k : k + together] for k in range(0, len(seen) - together + 1, together)]

    def act(policy: AgentPolicy, group: list[dict]) -> None:
        policy.act(group[0]) if together == 1 else policy.act_together(group)

    act(single, groups[0]), act(bagged, groups[0])  # warm-up
    spent = {id(single): 0.0, id(bagged): 0.0}
    for i, group in enumerate(groups):
        for policy in (single, bagged) if i % 2 == 0 else (bagged, single):
            start = time.perf_counter()
            act(policy, group)
            spent[id(policy)] += time.perf_counter() - start
    decisions = together * len(groups)
    return spent[id(single)] / decisions, spent[id(bagged)] / decisions


def run(args: argparse.Namespace) -> None:
    torch.set_num_threads(1)  # as in an evaluation worker process
    scales, overrides = scales_and_overrides(args)
    for scale in scales:
        with tempfile.TemporaryDirectory() as tmp:
            folder = Path(tmp)
            random_agent(folder, scale, args.town, overrides)
            single, bagged = AgentPolicy(folder, bagging="none"), AgentPolicy(folder, bagging="q_mean")
            seen = observations(single.config.env, args.decisions)
            lockstep = int(composed_config([f"scale={scale}", *overrides]).evaluate.episodes_per_worker)
            timed = [paired_seconds(single, bagged, seen) for _ in range(args.repeats)]
            one, three = (statistics.median(t) for t in zip(*timed))
            agent = single.config.agent
            print(
                f"[{scale}] camera {single.config.resolution}x{single.config.resolution}, "
                f"head {agent.hidden}/{agent.branch_hidden}, "
                f"K = {agent.k_taus}"
            )
            print(f"  decision, 1 snapshot: {1000 * one:.1f} ms; {BAG_SIZE} snapshots bagged: {1000 * three:.1f} ms")
            print(f"  bagging overhead: {100 * (three - one) / one:.1f}%")
            timed = [paired_seconds(single, bagged, seen, lockstep) for _ in range(args.repeats)]
            one, three = (statistics.median(t) for t in zip(*timed))
            print(
                f"  in lockstep ({lockstep} episodes): a decision {1000 * one:.2f} ms, bagged {1000 * three:.2f} ms; "
                f"overhead {100 * (three - one) / one:.1f}%"
            )
            env = replace(single.config.env, world=replace(single.config.env.world, mode="eval"))
            record = run_episode(env.make(), bagged, None, seed=1, max_steps=args.decisions)
            print(f"  protocol env steps/s with the bagged agent (one process, one thread): {record.steps_per_s:.1f}")
            alone, together = lockstep_rates(bagged, env, args.decisions, lockstep)
            print(
                f"  env steps/s of {lockstep} episodes one at a time: {alone:.1f}; in lockstep: {together:.1f} "
                f"(x{together / alone:.2f})"
            )


def lockstep_rates(
    policy: AgentPolicy, env: EnvSpec, decisions: int, lockstep: int, blocks: int = 8
) -> tuple[float, float]:
    """Medians of env steps/s of ``lockstep`` episodes driven by ``policy`` one step of each
    at a time (``act``) and together (``act_together``, as ``evaluate.episodes_per_worker``
    drives them), in alternating blocks of ``decisions`` steps (which goes first alternates)."""
    envs = [env.make() for _ in range(lockstep)]
    seen = [e.reset(seed=k)[0] for k, e in enumerate(envs)]

    def advance(k: int, control: np.ndarray) -> None:
        seen[k], _, terminated, truncated, _ = envs[k].step(control)
        if terminated or truncated:  # a random agent leaves the road: the next episode
            seen[k] = envs[k].reset()[0]

    def alone(steps: int) -> None:
        for _ in range(steps):
            for k in range(lockstep):
                advance(k, policy.act(seen[k]))

    def together(steps: int) -> None:
        for _ in range(steps):
            for k, control in enumerate(policy.act_together(seen)):
                advance(k, control)

    alone(2), together(2)  # warm-up
    rates = {alone: [], together: []}
    for block in range(blocks):
        for drive in (alone, together) if block % 2 == 0 else (together, alone):
            start = time.perf_counter()
            drive(decisions // lockstep)
            rates[drive].append(lockstep * (decisions // lockstep) / (time.perf_counter() - start))
    return statistics.median(rates[alone]), statistics.median(rates[together])
