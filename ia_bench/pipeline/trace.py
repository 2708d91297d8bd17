"""``python -m ia_bench.pipeline.trace AGENT [overrides] --episodes 1:0 4:1``: where an agent's
protocol episodes go wrong (``ia_bench.evaluation.trace``).

The evaluate stage's protocol for the agent, composed as the app composes it: the further
arguments are the app's overrides, so give the agent's scale and seed (the job's seed draws the
protocol's episodes). For each episode (``scenario:run``): its record, every standstill of at
least ``--standstill-s``, and the ground truth of its last seconds::

    python -m ia_bench.pipeline.trace .ia_bench_cache/agent/<key> scale=mini seed=1 --episodes 1:0 4:1
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd
from hydra.errors import HydraException

from ia_bench.config import ConfigError
from ia_bench.evaluation.trace import standstills, trace
from ia_bench.pipeline.evaluate import URBAN
from ia_bench.pipeline.stages import agent_evaluation, agent_tool_parser

LAST_S = 3.0  # the last seconds shown of each episode...
LAST_EVERY = 5  # ...every this many decisions (0.5 s at 10 Hz)


def episode(text: str) -> tuple[int, int]:
    index, sep, run = text.partition(":")
    if not (sep and index.isdigit() and run.isdigit()):
        raise argparse.ArgumentTypeError(f"{text!r}: scenario:run, e.g. 1:0")
    return int(index), int(run)


def main(argv: list[str] | None = None) -> None:
    parser = agent_tool_parser("python -m ia_bench.pipeline.trace", __doc__, "scale=mini seed=1")
    parser.add_argument("--episodes", nargs="+", type=episode, default=[(0, 0)], help="scenario:run (default 0:0)")
    parser.add_argument("--standstill-s", type=float, default=10.0, help="the shortest standstill shown (s)")
    parser.add_argument("--csv", type=Path, help="also write every decision's ground truth here")
    args = parser.parse_args(argv)
    try:
        _, plan = agent_evaluation(args.agent, args.overrides)
        protocol = plan.protocols[URBAN]
        policy, env = plan.policies[0].build(), protocol.env.make()
        traced = []
        for index, run in args.episodes:
            record, frames = trace(env, policy, protocol, index, run)
            traced.append(frames.assign(scenario=index, run=run))
            _print(record, frames, args.standstill_s)
    except (ConfigError, HydraException, KeyError) as error:
        parser.error(str(error).strip("'\""))
    if args.csv is not None:
        pd.concat(traced).to_csv(args.csv, index=False)


def _print(record, frames: pd.DataFrame, standstill_s: float) -> None:
    print(
        f"scenario {record.scenario} run {record.run} (seed {record.seed}, {record.weather}): {record.reason} "
        f"after {record.steps} steps ({record.sim_time_s:.0f} s), {record.distance_m:.0f} m, "
        f"{record.intersections_crossed} of {record.intersections_total} intersections crossed"
    )
    stood = standstills(frames, standstill_s)
    if len(stood):
        print(f"  standstills of {standstill_s:g} s or more:")
        print(stood.to_string(index=False, float_format=lambda v: f"{v:.1f}"))
    last = frames[frames["t_s"] > frames["t_s"].iloc[-1] - LAST_S].iloc[::-LAST_EVERY].iloc[::-1]  # ending on the last
    print(f"  its last {LAST_S:g} s:")
    print(last.to_string(index=False, float_format=lambda v: f"{v:.2f}"))


if __name__ == "__main__":
    main()
