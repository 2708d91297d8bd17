"""``python -m ia_bench.evaluation.check AGENT_FOLDER``: how far an agent drives before an episode ends.

The RL phase's learning check: each snapshot of a trained agent (greedy: the noisy layers'
mean weights) and a uniformly random policy drive ``--episodes`` episodes of the agent's own
training world (its terminations: collision, red light, beyond D_max, stuck), each up to
``--max-steps``, and the mean distance driven is printed per snapshot (the learning curve),
with how the episodes ended (``duration``: they reached ``--max-steps``). Each snapshot drives
alone, or with ``--bagging q_mean|release`` as the bag of it and the two before it, as the
evaluation protocol drives it (``ia_bench.evaluation.policies``).
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

import numpy as np

from ia_bench.config import ConfigError
from ia_bench.evaluation.episode import EpisodeRecord, run_episode
from ia_bench.evaluation.policies import BAGGING, AgentPolicy, RandomPolicy, bag
from ia_bench.rl.snapshots import load_config, snapshot_steps


def drive(
    folder: Path, step: int | None, episodes: int, max_steps: int, seed: int = 0, bagging: str = "none"
) -> list[EpisodeRecord]:
    """The episodes of the snapshot (or bag) at ``step``, greedy, or with None of a random policy."""
    config = load_config(folder)
    env = config.env.make()
    policy = RandomPolicy(config.actions) if step is None else AgentPolicy(Path(folder), step, bagging)
    return [run_episode(env, policy, None, seed * 1000 + episode, max_steps=max_steps) for episode in range(episodes)]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m ia_bench.evaluation.check", description=__doc__)
    parser.add_argument("agent", type=Path, help="an agent's folder (.ia_bench_cache/agent/<key>)")
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--max-steps", type=int, default=900, help="per episode (10 per simulated second)")
    parser.add_argument("--seed", type=int, default=100, help="episode seeds, apart from training's")
    parser.add_argument(
        "--snapshots", type=int, nargs="+", help="only the snapshots of these actor steps (default: every one)"
    )
    parser.add_argument(
        "--bagging",
        choices=BAGGING,
        default="none",
        help="none: each snapshot alone; q_mean or release: with the two snapshots before it",
    )
    args = parser.parse_args(argv)
    steps = snapshot_steps(args.agent)
    missing = sorted(set(args.snapshots or []) - set(steps))
    if missing:
        parser.error(f"--snapshots: {args.agent} has no snapshot at step(s) {missing} (it has {steps})")
    if args.bagging != "none":
        try:  # every bag's snapshots are there, before any episode is driven
            for step in args.snapshots or steps:
                bag(steps, load_config(args.agent).agent.snapshot_every, step)
        except ConfigError as error:
            parser.error(str(error))
    print(
        f"{'policy (actor step)':>20}  mean distance (m) over {args.episodes} episodes, "
        f"each up to {args.max_steps} steps, "
        f"bagging {args.bagging}"
    )
    for step in [None, *(args.snapshots or steps)]:
        records = drive(args.agent, step, args.episodes, args.max_steps, args.seed, args.bagging)
        metres = [r.distance_m for r in records]
        ends = ", ".join(f"{reason} {n}" for reason, n in sorted(Counter(r.reason for r in records).items()))
        name = "random" if step is None else str(step)
        print(
            f"{name:>20}  {np.mean(metres):8.1f}   ({', '.join(f'{x:.0f}' for x in metres)}; ended: {ends})", flush=True
        )


if __name__ == "__main__":
    main()
