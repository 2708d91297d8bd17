"""The heads where the agent drives: its encoder's lateral-distance and rotation heads against
the ground truth of the frames the agent meets, and of the autopilot's under the dataset's
camera augmentation (``python -m ia_bench.pipeline.perception`` composes the protocol and
prints the table).

The supervised phase measures its heads on the autopilot's frames (``ia_bench.affordance.
measure``), where the car keeps its lane and only the viewpoint augmentation moves the camera
off it. An RL agent drives elsewhere: it drifts, turns too late and weaves, and its perception
has to hold there (the paper, Section 4.2: the augmentation is "mandatory to obtain good
performance during the RL training phase"). The errors count the frames a training episode can
be in (within the reward's ``d_max_m`` and ``angle_max_deg``), and the table says how far out
those frames lie (the 95th percentile of the ground truth) and how many lie beyond the
augmentation, where the heads never saw a frame.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from ia_bench.affordance.features import FrozenEncoder, frozen_encoder
from ia_bench.config import ConfigError
from ia_bench.env import UrbanDrivingEnv
from ia_bench.evaluation.episode import Policy
from ia_bench.evaluation.policies import AgentPolicy, AutopilotPolicy
from ia_bench.evaluation.protocol import Protocol
from ia_bench.precision import resolve_precision
from ia_bench.sim.spec import WorldSpec
from ia_bench.vocab import Command


@dataclass(frozen=True)
class Augmentation:
    """The dataset's viewpoint augmentation: the camera moved up to +-``lateral_m`` sideways and
    turned up to +-``yaw_deg`` (``dataset.lateral_augment_m``, ``dataset.yaw_augment_deg``)."""

    lateral_m: float
    yaw_deg: float


def drive(env: UrbanDrivingEnv, driver: Policy, heads: FrozenEncoder, protocol: Protocol, name: str) -> pd.DataFrame:
    """One row per frame of every protocol episode that ``driver`` drives: the ground truth
    (for the camera's viewpoint) and the heads' reading of the same frame, with its command."""
    rows = []
    for index, run, seed in tqdm(protocol.episodes(), desc=name, unit="episode"):

        def read(observation: dict, info: dict, index: int = index, run: int = run) -> None:
            heads_read = heads.affordances(observation["image"][None], [observation["command"]])[0]
            truth = info["affordances"]
            rows.append(
                {
                    "driver": name,
                    "scenario": index,
                    "run": run,
                    "weather": info["weather"],
                    "command": int(observation["command"]),
                    "lateral_true_m": truth["lateral_distance"],
                    "lateral_heads_m": heads_read["lateral_distance"],
                    "rotation_true_deg": np.degrees(truth["rotation"]),
                    "rotation_heads_deg": np.degrees(heads_read["rotation"]),
                }
            )

        protocol.drive(env, driver, index, run, seed, watch=read)
    return pd.DataFrame(rows)


def summarise(frames: pd.DataFrame, world: WorldSpec, augmentation: Augmentation) -> dict[str, float]:
    """The heads' errors over a driver's frames within the reward's range, and where those lie."""
    lateral, rotation = frames["lateral_true_m"].abs(), frames["rotation_true_deg"].abs()
    within = frames[(lateral <= world.reward.d_max_m) & (rotation <= world.reward.angle_max_deg)]
    out = {"frames": len(frames), "in_range_pct": 100.0 * len(within) / max(len(frames), 1)}
    for name, bound in (("lateral", augmentation.lateral_m), ("rotation", augmentation.yaw_deg)):
        unit = "m" if name == "lateral" else "deg"
        true, read = within[f"{name}_true_{unit}"], within[f"{name}_heads_{unit}"]
        out[f"{name}_mae_{unit}"] = float((read - true).abs().mean())
        out[f"{name}_corr"] = (
            float(np.corrcoef(read, true)[0, 1]) if true.nunique() > 1 and read.nunique() > 1 else float("nan")
        )
        out[f"{name}_q95_{unit}"] = float(true.abs().quantile(0.95)) if len(within) else float("nan")
        out[f"{name}_beyond_augment_pct"] = 100.0 * float((true.abs() > bound).mean()) if len(within) else float("nan")
    return out


def measure(
    protocol: Protocol,
    agent: AgentPolicy,
    augmentation: Augmentation,
    encoder: Path | None = None,
    precision: str | None = None,
    by_command: bool = False,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(table, frames): a row per driver (the agent, the autopilot with its camera moved by
    ``augmentation``), or per driver and command with ``by_command`` (the heads may hold on the
    lane and fail where the route turns), and every frame. ``encoder``, a checkpoint, holds the
    heads (default: the agent's), read in ``precision`` (default: as the agent read them, its
    ``encoder_precision``)."""
    config = agent.config
    encoder = encoder or (Path(config.encoder) if config.encoder else None)
    if encoder is None:
        raise ConfigError(f"the agent's {config.torso!r} torso reads no encoder; name one with --encoder")
    heads = frozen_encoder(
        encoder, resolve_precision(precision or config.agent.encoder_precision), config.agent.encoder_runtime
    )
    augmented = replace(
        protocol.env.camera, lateral_augment_m=augmentation.lateral_m, yaw_augment_deg=augmentation.yaw_deg
    )
    frames = pd.concat(
        [
            drive(protocol.env.make(), agent, heads, protocol, "agent"),
            drive(
                replace(protocol.env, camera=augmented).make(),
                AutopilotPolicy(),
                heads,
                protocol,
                "autopilot",
            ),
        ]
    )
    # the agent's reward, whose range its training episodes keep to
    world = config.env.world
    keys = ["driver", "command"] if by_command else ["driver"]
    table = pd.DataFrame(
        [
            {**dict(zip(keys, key)), **summarise(group, world, augmentation)}
            for key, group in frames.groupby(keys, sort=False)
        ]
    )
    if by_command:
        table["command"] = [Command(c).name.lower() for c in table["command"]]
    return table, frames
