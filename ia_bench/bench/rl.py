"""The RL phase's throughput: the learner, one actor, the train stage's loop, the replay's memory.

Every size is the train stage's own: the app's config composed with ``scale=<s>`` on
``--town`` with its default traffic, the encoder's precision, runtime and device resolved as
the stage resolves them (``auto``); the frozen encoder is a random ResNet-18 of the scale's
input and grid (speed does not depend on its weights). For each scale, three lines with fixed
prefixes that a script can read:

    learner updates/s [mini]: X (...)
    actor env steps/s [mini]: X (1 actor, N envs)
    loop env steps/s [mini]: X (updates/s Y, samples per env step Z)

the last timed over ``--loop-s`` seconds of the stage's real loop (``ia_bench.rl.apex.train``,
its backend, once the learner has begun), and baselines measured in the same run:

* the learner: with the paper's 8192 features (grid 4) at the same head, and with every command
  branch computed and the active one masked (the authors' release); the Figure 7 torsos
  trained from pixels (not with ``--quick``);
* the actor: with one env, and the frozen encoder alone in each runtime (torch, OpenVINO, and
  OpenVINO int8 where NNCF is installed);
* the loop: the inline backend, actors and learner in turns in one process;
* the replay's bytes per transition against the pixel replays (4 x 84 x 84 grayscale,
  4 x 288 x 288 x 3 RGB), which RL from images needs.

Any of the app's overrides apply to every scale (``python -m ia_bench.bench rl --scales mini
apex.envs_per_actor=16``). Medians of ``--repeats``. ``--quick`` (one repeat, 20 s loops, no pixel torsos, no Ray):
under 3 minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from ia_bench.affordance.features import FrozenEncoder, frozen_encoder
from ia_bench.affordance.model import AffordanceModel, EncoderVariant, frames_tensor
from ia_bench.affordance.runtime import (
    INT8,
    openvino_installed,
    quantization_installed,
    quantize,
    quantized_path,
)
from ia_bench.affordance.train import save_model
from ia_bench.pipeline.stages import composed_rl_config
from ia_bench.rl import inputs
from ia_bench.rl.apex import train
from ia_bench.rl.backends import RayBackend, build_actor, learner_threads
from ia_bench.rl.learner import Learner, make_network
from ia_bench.rl.networks import ConditionalIQN
from ia_bench.rl.replay import PrioritizedReplay
from ia_bench.rl.spec import ActorConfig
from ia_bench.vocab import PIXEL_TORSOS, RL_TORSOS

STATE_NOTES = {
    "frozen": "the frozen encoder's features, fp16, at the paper's grid",
    "predicted": "its heads' affordances, fp32: CAL-like",
    "explicit": "the ground-truth affordances, fp32: the oracle",
}
PAPER_RESOLUTION = 288
PAPER_GRID = 4
WARM_UP = 20  # actor steps before timing (first calls, lazy allocations)


def add_scales_and_overrides(parser: argparse.ArgumentParser, example: str) -> None:
    """A bench's ``--scales`` and the app's overrides on every scale (read by :func:`scales_and_overrides`)."""
    parser.add_argument("overrides", nargs="*", help=f"the app's overrides on every scale ({example} ...)")
    parser.add_argument("--scales", nargs="+", default=["mini", "paper"])


def scales_and_overrides(args: argparse.Namespace) -> tuple[list[str], tuple[str, ...]]:
    """The scales and the overrides of a bench's command line: argparse gives ``--scales`` what
    follows it, overrides after the scales too."""
    overrides = [s for s in args.scales if "=" in s]
    return [s for s in args.scales if "=" not in s], (*args.overrides, *overrides)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_scales_and_overrides(parser, "apex.envs_per_actor=8 rl.update_every=16")
    parser.add_argument("--town", default="town05")
    parser.add_argument("--updates", type=int, default=20, help="learner updates per timing")
    parser.add_argument(
        "--loop-s", type=float, default=30.0, help="seconds of the train loop timed, once the learner has begun"
    )
    parser.add_argument("--ray", action=argparse.BooleanOptionalAction, default=False, help="also time 2 Ray actors")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--quick", action="store_true", help="one repeat, 20 s loops, no pixel torsos nor Ray: under 3 minutes"
    )


def stage_config(scale: str, town: str, encoder: Path, overrides: tuple[str, ...] = ()) -> ActorConfig:
    """The train stage's ActorConfig at ``scale`` on ``town`` (its default traffic), reading ``encoder``."""
    return composed_rl_config([f"scale={scale}", f"town={town}", "encoder=all", *overrides], encoder)


def save_random_encoder(path: Path, config: ActorConfig, int8: bool | None = None) -> None:
    """A random frozen ResNet-18 of the config's input and grid at ``path`` (the paper's random
    baseline); with ``int8`` (by default: where the config's encoder runs in int8) its int8
    model beside it, calibrated on random stacks (its speed does not depend on them)."""
    model = AffordanceModel(config.resolution, replace(EncoderVariant.preset("random"), state_grid=config.state_grid))
    save_model(path, model)
    if (config.agent.encoder_precision == INT8) if int8 is None else int8:
        size = config.resolution
        stacks = np.random.default_rng(0).integers(0, 256, (64, 4, size, size, 3), dtype=np.uint8)
        quantize(model.encoder, frames_tensor(stacks, 4).numpy(), quantized_path(path))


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
    replay = PrioritizedReplay(
        n + 8, 1, config.state_shape, config.state_dtype, n_step=agent.n_step, gamma=agent.gamma, seed=0
    )
    action = rng.integers(0, config.actions.n, n)
    states = (
        rng.integers(0, 256, (n, *config.state_shape))
        if config.torso in PIXEL_TORSOS
        else rng.normal(size=(n, *config.state_shape))
    )
    replay.add(
        0,
        0,
        {
            "state": states,
            "speed": rng.random((n, 4)),
            "steer": rng.random((n, 4)),
            "command": rng.integers(0, 6, n),
            "action": action,
            "reward": rng.random(n),
            "terminal": np.zeros(n, bool),
        },
    )
    replay.set_priorities(0, np.arange(n - agent.n_step), np.ones(n - agent.n_step))
    return replay


def learner_rate(config: ActorConfig, updates: int, released: bool = False) -> float:
    """Updates/s on the torch threads the train loop gives the learner (``learner_threads``)."""
    before = torch.get_num_threads()
    torch.set_num_threads(learner_threads(config.apex))
    try:
        return _learner_rate(config, updates, released)
    finally:
        torch.set_num_threads(before)


def _learner_rate(config: ActorConfig, updates: int, released: bool) -> float:
    torch.manual_seed(0)
    learner = Learner(make_network(config), _filled_replay(config, np.random.default_rng(0)), config.agent, seed=0)
    if released:
        for net in (learner.online, learner.target):
            net.forward = released_forward.__get__(net)
    for _ in range(2):  # warm-up
        learner.update(0.4)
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


def actor_rate(config: ActorConfig) -> float:
    """Env steps/s of one actor over one local buffer's worth of steps (one push with its
    priorities included), on the actors' torch threads."""
    threads = torch.get_num_threads()
    torch.set_num_threads(config.apex.actor_threads)
    try:
        actor = build_actor(config, 0)
        actor.run(WARM_UP)
        start = time.perf_counter()
        done = actor.run(config.apex.local_buffer).steps
        return done / (time.perf_counter() - start)
    finally:
        torch.set_num_threads(threads)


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


class _Timed(Exception):
    """Raised from the loop's log once its time is up."""


def loop_rate(config: ActorConfig, seconds: float) -> tuple[float, float]:
    """(env steps/s, learner updates/s) of the train stage's loop over ``seconds`` by the wall
    clock, from the first round after the learner began (the replay at ``learn_start``)."""
    marks: list[tuple[float, int, int]] = []  # (time, actor steps, learner updates) once learning has begun

    def log(metrics: dict[str, float], step: int) -> None:
        if "loss" in metrics:
            marks.append((time.perf_counter(), step, int(metrics["learner_updates"])))
            if marks[-1][0] - marks[0][0] >= seconds:
                raise _Timed

    with tempfile.TemporaryDirectory() as folder, contextlib.suppress(_Timed):
        train(replace(config, agent=replace(config.agent, steps=10**9)), folder, log, progress_bar=False)
    (t0, s0, u0), (t1, s1, u1) = marks[0], marks[-1]
    return (s1 - s0) / (t1 - t0), (u1 - u0) / (t1 - t0)


def run(args: argparse.Namespace) -> None:
    args.scales, args.overrides = scales_and_overrides(args)
    repeats, loop_s = (1, min(args.loop_s, 20.0)) if args.quick else (args.repeats, args.loop_s)
    for scale in args.scales:
        bench_scale(scale, args, repeats, loop_s)
    print(
        f"replay bytes per transition at {PAPER_RESOLUTION}x{PAPER_RESOLUTION} "
        "(state + history + action/reward), by RL torso:"
    )
    frozen = replay_bytes("frozen")
    for torso in RL_TORSOS:
        size = replay_bytes(torso)
        print(f"  {torso:>9}: {size:>9,}  ({STATE_NOTES.get(torso, f'{size / frozen:.1f}x frozen')})")


def bench_scale(scale: str, args: argparse.Namespace, repeats: int, loop_s: float) -> None:
    def median(measure) -> float:
        return statistics.median(measure() for _ in range(repeats))

    with tempfile.TemporaryDirectory() as tmp:
        encoder = Path(tmp) / "encoder.pt"
        config = stage_config(scale, args.town, encoder, args.overrides)
        agent, apex, resolution = config.agent, config.apex, config.resolution
        save_random_encoder(encoder, config, int8=quantization_installed())  # int8 timed wherever it runs
        runtime = frozen_encoder(encoder, agent.encoder_precision, agent.encoder_runtime).runtime
        grid = config.state_grid
        projected = f", projected to {agent.state_projection}" if agent.state_projection else ""
        print(
            f"[{scale}] head {agent.hidden}/{agent.branch_hidden}, "
            f"N = N' = {agent.n_taus}/{agent.n_target_taus}, K = {agent.k_taus}, "
            f"batch {agent.batch_size} every {agent.update_every} env steps, camera {resolution}x{resolution}, "
            f"features {inputs.state_size('frozen', grid)} (512 x {grid} x {grid}){projected}, "
            f"encoder {agent.encoder_precision} on {runtime}, {apex.actors} actor(s) "
            f"x {apex.envs_per_actor} env(s), backend {apex.backend}, {learner_threads(apex)} learner thread(s)"
        )

        ours = median(lambda: learner_rate(config, args.updates))
        paper_grid = replace(config, state_grid=PAPER_GRID, agent=replace(agent, state_projection=0))
        paper = (config.state_grid, agent.state_projection) == (PAPER_GRID, 0)
        wide = ours if paper else median(lambda: learner_rate(paper_grid, args.updates))
        release = median(lambda: learner_rate(config, args.updates, released=True))
        print(
            f"learner updates/s [{scale}]: {ours:.2f} "
            f"(the paper's {paper_grid.state_size} features: {wide:.2f}, {ours / wide:.2f}x; "
            f"every branch masked, the release's: {release:.2f}, {ours / release:.2f}x)"
        )
        # the pixel torsos train a CNN per update: only at the first scale
        if scale == args.scales[0] and not args.quick:
            rates = {
                torso: median(
                    lambda torso=torso: learner_rate(replace(config, encoder=None, torso=torso), args.updates)
                )
                for torso in PIXEL_TORSOS
            }
            print(
                "  learner updates/s trained from pixels (Figure 7): "
                + ", ".join(f"{torso} {rate:.2f} ({ours / rate:.1f}x slower)" for torso, rate in rates.items())
            )

        rate = median(lambda: actor_rate(config))
        one = replace(config, apex=replace(apex, envs_per_actor=1))
        single = median(lambda: actor_rate(one)) if apex.envs_per_actor > 1 else rate
        print(
            f"actor env steps/s [{scale}]: {rate:.1f} "
            f"(1 actor, {apex.envs_per_actor} envs; with 1 env: {single:.1f}, {rate / single:.2f}x)"
        )
        _encoder_line(encoder, resolution, apex.envs_per_actor, agent.encoder_precision, repeats, apex.actor_threads)
        if args.ray and not args.quick:
            ray = median(lambda: ray_actor_rate(config))
            print(f"  actor env steps/s, Ray, 2 actors together: {ray:.1f} ({ray / rate:.2f}x one actor)")

        steps, updates = loop_rate(config, loop_s)
        inline_steps, inline_updates = loop_rate(replace(config, apex=replace(apex, backend="inline")), loop_s)
        print(
            f"loop env steps/s [{scale}]: {steps:.1f} "
            f"(updates/s {updates:.1f}, samples per env step {agent.batch_size * updates / steps:.2f}; "
            f"backend {apex.backend}; inline, in turns: {inline_steps:.1f} steps/s, {inline_updates:.1f} updates/s, "
            f"{steps / inline_steps:.2f}x)"
        )


def _encoder_line(encoder: Path, resolution: int, batch: int, precision: str, repeats: int, threads: int) -> None:
    """The frozen encoder alone on an actor's batch, in each installed runtime, on the actors' threads."""
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        float_precision = "fp32" if precision == INT8 else precision
        encoders = {"torch": lambda: frozen_encoder(encoder, float_precision, "torch")}
        if openvino_installed():
            encoders["openvino"] = lambda: frozen_encoder(encoder, float_precision, "openvino")
        if quantization_installed():
            encoders["openvino int8"] = lambda: frozen_encoder(encoder, INT8)
        ms = {
            name: 1000 * statistics.median(encoder_seconds(make(), resolution, batch) for _ in range(repeats)) / batch
            for name, make in encoders.items()
        }
    finally:
        torch.set_num_threads(before)
    ratios = (
        ", ".join(f"{name} {ms['torch'] / v:.2f}x" for name, v in ms.items() if name != "torch")
        or "OpenVINO not installed"
    )
    print(
        f"  frozen encoder, a batch of {batch}, {float_precision}, {threads} thread(s): "
        + ", ".join(f"{r} {v:.2f} ms a frame" for r, v in ms.items())
        + f" (against torch: {ratios})"
    )


def replay_bytes(torso: str) -> int:
    """Bytes per transition of the replay an agent with this torso trains from, at the paper's size."""
    return PrioritizedReplay(
        64, 1, inputs.state_shape(torso, PAPER_RESOLUTION), inputs.state_dtype(torso)
    ).nbytes_per_transition
