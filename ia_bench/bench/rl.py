"""The RL phase's throughput: learner updates/s, actor steps/s (inline, Ray), replay memory.

Sizes: the ``rl`` and ``apex`` blocks of ``conf/config.yaml`` with a scale's overrides
(``--scales mini paper``), the camera at that scale's resolution, the frozen encoder a
random ResNet-18 (speed does not depend on its weights), on ``--town`` with its traffic.

Baselines measured in the same run:
* the learner's update with every command branch computed and the active one masked (the
  authors' release) against ours, which routes each sample through its own branch only;
* at the first scale, the learner's update of the Figure 7 baselines, which train their
  torso (DQN at 84x84, DQN and ResNet-18 at full size) from pixels, against the frozen one's;
* the frozen encoder on an actor's batch (its envs' frame stacks) in bf16 (a bfloat16,
  channels-last copy of the weights, as the mini scale runs it) against fp32;
* the replay's bytes per transition against the pixel replays of the Figure 7 baselines
  (4 x 84 x 84 grayscale, 4 x 288 x 288 x 3 RGB), which RL trains from images.
Medians of ``--repeats``.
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
import yaml

from ia_bench.affordance.features import FrozenEncoder
from ia_bench.affordance.model import AffordanceModel, EncoderVariant
from ia_bench.affordance.train import save_model
from ia_bench.rl import inputs
from ia_bench.rl.actions import ActionSet
from ia_bench.rl.backends import RayBackend, build_actor
from ia_bench.rl.learner import Learner, make_network
from ia_bench.rl.networks import ConditionalIQN
from ia_bench.rl.replay import PrioritizedReplay
from ia_bench.rl.spec import ActorConfig, AgentSpec, ApexSpec
from ia_bench.sim.spec import conf_dir, preset
from ia_bench.vocab import PIXEL_TORSOS, RL_TORSOS

STATE = 8192
STATE_NOTES = {"frozen": "the frozen encoder's features, fp16", "predicted": "its heads' affordances, fp32: CAL-like",
               "explicit": "the ground-truth affordances, fp32: the oracle"}
PAPER_RESOLUTION = 288
WARM_UP = 20  # actor steps before timing (first calls, lazy allocations)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scales", nargs="+", default=["mini", "paper"])
    parser.add_argument("--town", default="town05")
    parser.add_argument("--updates", type=int, default=5)
    parser.add_argument("--ray", action=argparse.BooleanOptionalAction, default=True, help="also time 2 Ray actors")
    parser.add_argument("--repeats", type=int, default=3)


def scale_config(scale: str) -> tuple[AgentSpec, ApexSpec, int]:
    """(agent, actors, camera resolution) of a scale, as the app composes them."""
    base = yaml.safe_load((conf_dir() / "config.yaml").read_text())
    apex = preset("apex", "inline")
    override = preset("scale", scale)
    rl = {**base["rl"], **override.get("rl", {})}
    rl.pop("memory_multi_town")  # the app's replay size for multi-town training; the benchmark trains in one town
    agent = AgentSpec.from_dict(rl)
    return agent, ApexSpec.from_dict({**apex, **override.get("apex", {})}), int(override.get("camera", {}).get("resolution", 96))


def released_forward(net: ConditionalIQN, state, speed, steer, command, taus) -> torch.Tensor:
    """The release's conditional head: every branch on every sample, then the command's mask."""
    z = net.trunk(state, speed, steer, taus)  # (B, N, H + 80)
    every = torch.stack([branch(z) for branch in net.branches], dim=1)  # (B, commands, N, A)
    mask = torch.nn.functional.one_hot(command, len(net.branches)).float()[:, :, None, None]
    return (every * mask).sum(dim=1)


def _filled_replay(config: ActorConfig, rng: np.random.Generator) -> PrioritizedReplay:
    """A replay of random transitions of the config's state (features or pixels)."""
    agent = config.agent
    n = min(agent.memory, 4 * agent.batch_size * 20)
    replay = PrioritizedReplay(n + 8, 1, config.state_shape, config.state_dtype, n_step=agent.n_step, gamma=agent.gamma, seed=0)
    action = rng.integers(0, 108, n)
    states = rng.integers(0, 256, (n, *config.state_shape)) if config.torso in PIXEL_TORSOS else rng.normal(size=(n, *config.state_shape))
    replay.add(0, 0, {"state": states, "speed": rng.random((n, 4)), "steer": rng.random((n, 4)),
                      "command": rng.integers(0, 6, n), "action": action, "reward": rng.random(n), "terminal": np.zeros(n, bool)})
    replay.set_priorities(0, np.arange(n - agent.n_step), np.ones(n - agent.n_step))
    return replay


def learner_rate(config: ActorConfig, updates: int, released: bool) -> float:
    torch.manual_seed(0)
    agent = config.agent
    learner = Learner(make_network(config), _filled_replay(config, np.random.default_rng(0)), agent, seed=0)
    if released:
        for net in (learner.online, learner.target):
            net.forward = released_forward.__get__(net)
    learner.update(0.4)  # warm-up
    start = time.perf_counter()
    for _ in range(updates):
        learner.update(0.4)
    return updates / (time.perf_counter() - start)


def encoder_seconds(encoder: FrozenEncoder, resolution: int, batch: int, calls: int = 10) -> float:
    """Seconds per call of the frozen encoder on ``batch`` random frame stacks."""
    stacks = np.random.default_rng(0).integers(0, 256, (batch, 4, resolution, resolution, 3), dtype=np.uint8)
    encoder.features(stacks)  # warm-up
    start = time.perf_counter()
    for _ in range(calls):
        encoder.features(stacks)
    return (time.perf_counter() - start) / calls


def actor_config(agent: AgentSpec, apex: ApexSpec, resolution: int, town: str, encoder: str) -> ActorConfig:
    env = {"town": town, "traffic": "default", "world": {"mode": "train"}, "camera": {"resolution": resolution}}
    return ActorConfig(env=env, encoder=encoder, actions=ActionSet.preset("steer27"), agent=agent, apex=apex, seed=0)


def inline_actor_rate(config: ActorConfig) -> float:
    """Env steps/s of one actor over one local buffer's worth of steps (one push with its
    priorities included)."""
    actor = build_actor(config, 0)
    actor.run(WARM_UP)
    start = time.perf_counter()
    done = actor.run(config.apex.local_buffer).steps
    return done / (time.perf_counter() - start)


def ray_actor_rate(config: ActorConfig) -> float:
    """Env steps/s of 2 Ray actors together, each over one local buffer's worth of steps."""
    config = replace(config, apex=replace(config.apex, backend="ray", actors=2))
    backend = RayBackend(config, 0, [0] * config.apex.streams)
    weights = make_network(config).state_dict()
    try:
        ref = backend.ray.put(weights)
        backend.ray.get([a.run.remote(ref, WARM_UP) for a in backend.actors])
        start = time.perf_counter()
        reports = backend.ray.get([a.run.remote(ref, config.apex.local_buffer) for a in backend.actors])
        return sum(r.steps for r in reports) / (time.perf_counter() - start)
    finally:
        backend.close()


def run(args: argparse.Namespace) -> None:
    for scale in args.scales:
        agent, apex, resolution = scale_config(scale)
        print(f"[{scale}] head {agent.hidden}/{agent.branch_hidden}, N = N' = {agent.n_taus}/{agent.n_target_taus}, K = {agent.k_taus}, "
              f"batch {agent.batch_size}, camera {resolution}x{resolution}, {apex.envs_per_actor} env(s) per actor")
        with tempfile.TemporaryDirectory() as tmp:
            encoder = Path(tmp) / "encoder.pt"
            save_model(encoder, AffordanceModel(resolution, EncoderVariant.preset("random")))
            config = actor_config(replace(agent, encoder_precision="bf16"), apex, resolution, args.town, str(encoder))
            ours = statistics.median(learner_rate(config, args.updates, False) for _ in range(args.repeats))
            release = statistics.median(learner_rate(config, args.updates, True) for _ in range(args.repeats))
            print(f"  learner updates/s: {ours:.2f} (every branch, masked: {release:.2f}; ratio {ours / release:.2f}x)")
            if scale == args.scales[0]:  # the pixel torsos train a CNN per update: only at the first (smallest) scale
                rates = {torso: statistics.median(learner_rate(replace(config, encoder=None, torso=torso), args.updates, False)
                                                  for _ in range(args.repeats)) for torso in PIXEL_TORSOS}
                print("  learner updates/s trained from pixels (Figure 7): "
                      + ", ".join(f"{torso} {rate:.2f} ({ours / rate:.1f}x slower)" for torso, rate in rates.items()))
            frozen = {dtype: FrozenEncoder(encoder, dtype) for dtype in (None, torch.bfloat16)}  # loaded once each
            fp32, bf16 = (statistics.median(encoder_seconds(e, resolution, apex.envs_per_actor) for _ in range(args.repeats))
                          for e in frozen.values())
            print(f"  frozen encoder, a batch of {apex.envs_per_actor}: fp32 {1000 * fp32:.1f} ms, bf16 {1000 * bf16:.1f} ms "
                  f"(ratio {fp32 / bf16:.2f}x)")
            inline = statistics.median(inline_actor_rate(config) for _ in range(args.repeats))
            print(f"  actor steps/s, inline, 1 actor: {inline:.1f}")
            if args.ray:
                rate = statistics.median(ray_actor_rate(config) for _ in range(args.repeats))
                print(f"  actor steps/s, Ray, 2 actors together: {rate:.1f} (ratio to inline {rate / inline:.2f}x)")
    print(f"replay bytes per transition at {PAPER_RESOLUTION}x{PAPER_RESOLUTION} (state + history + action/reward), by RL torso:")
    frozen = replay_bytes("frozen")
    for torso in RL_TORSOS:
        size = replay_bytes(torso)
        print(f"  {torso:>9}: {size:>9,}  ({STATE_NOTES.get(torso, f'{size / frozen:.1f}x frozen')})")


def replay_bytes(torso: str) -> int:
    """Bytes per transition of the replay an agent with this torso trains from, at the paper's size."""
    return PrioritizedReplay(64, 1, inputs.state_shape(torso, PAPER_RESOLUTION), inputs.state_dtype(torso)).nbytes_per_transition
