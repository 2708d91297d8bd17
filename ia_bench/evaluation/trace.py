"""An agent's protocol episodes step by step: the ground truth it drove through, where it stood
still and for how long, and its last seconds.

The protocol's records say how an episode ended; a trace says where and why. A standstill in
which the reward's desired speed stayed above zero (a green light, nothing ahead) is the agent's
own choice, not the world's; the command, offsets and junction of the last seconds say what an
off-road end was doing. ``python -m ia_bench.pipeline.trace`` composes the protocol and prints it.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ia_bench.evaluation.episode import EpisodeRecord, Policy
from ia_bench.evaluation.protocol import Protocol
from ia_bench.vocab import Command, LightState

STANDING_MPS = 0.3  # slower than this is standing still
FREE_MPS = 1.0  # a desired speed above this: the reward asks the agent to move
STANDSTILL_COLUMNS = (
    "from_s",
    "to_s",
    "command",
    "green_pct",
    "free_pct",
    "light_distance_m",
    "nearest_obstacle_m",
    "lateral_m",
    "rotation_deg",
)


def trace(env, policy: Policy, protocol: Protocol, index: int, run: int) -> tuple[EpisodeRecord, pd.DataFrame]:
    """Drive the protocol's episode (scenario ``index``, ``run``) as the evaluate stage does: its
    record, and one row per decision of the ground truth the policy acted on."""
    seeds = {(i, r): seed for i, r, seed in protocol.episodes()}
    if (index, run) not in seeds:
        raise KeyError(f"scenario {index} run {run}: not an episode of this protocol ({len(seeds)} episodes)")
    rows = []

    def watch(observation: dict, info: dict) -> None:
        truth, state = info["affordances"], info["affordances"]["light_state"]
        rows.append(
            {
                "t_s": round(env.world.stats.time, 3),
                "speed_mps": truth["speed"],
                "desired_mps": info["desired_speed"],
                "command": Command(truth["command"]).name.lower(),
                "light": LightState(state).name.lower() if state >= 0 else "none",
                "light_distance_m": truth["light_distance"],
                "obstacle_distance_m": truth["obstacle_distance"],
                "in_intersection": bool(truth["in_intersection"]),
                "lateral_m": truth["lateral_distance"],
                "rotation_deg": float(np.degrees(truth["rotation"])),
            }
        )

    record = protocol.drive(env, policy, index, run, seeds[(index, run)], watch=watch)
    return record, pd.DataFrame(rows)


def standstills(frames: pd.DataFrame, min_s: float) -> pd.DataFrame:
    """Every stretch of at least ``min_s`` standing still: when, under which command, how much of
    it the light was green and the reward asked for motion (``free_pct``), where it stood."""
    standing = (frames["speed_mps"] < STANDING_MPS).to_numpy()
    stretch = np.cumsum(np.r_[True, standing[1:] != standing[:-1]])  # a label per run of equal values
    out = []
    for _, group in frames[standing].groupby(stretch[standing]):
        duration = float(group["t_s"].iloc[-1] - group["t_s"].iloc[0])
        if duration < min_s:
            continue
        out.append(
            {
                "from_s": group["t_s"].iloc[0],
                "to_s": group["t_s"].iloc[-1],
                "command": group["command"].mode().iloc[0],
                "green_pct": 100.0 * float((group["light"] == "green").mean()),
                "free_pct": 100.0 * float((group["desired_mps"] > FREE_MPS).mean()),
                "light_distance_m": group["light_distance_m"].iloc[0],
                "nearest_obstacle_m": group["obstacle_distance_m"].min(),
                "lateral_m": group["lateral_m"].mean(),
                "rotation_deg": group["rotation_deg"].mean(),
            }
        )
    return pd.DataFrame(out, columns=STANDSTILL_COLUMNS)
