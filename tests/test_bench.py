"""The benchmark command runs and prints its ratio (the figures themselves are not asserted)."""

from __future__ import annotations

import re
import subprocess
import sys

import numpy as np
import pytest

from ia_bench.affordance.features import frozen_encoder
from ia_bench.affordance.runtime import quantization_installed, quantized_path
from ia_bench.bench import smoke
from ia_bench.bench.rl import save_random_encoder, stage_config


def bench(*args: str) -> str:
    """``python -m ia_bench.bench ARGS``'s output; it must succeed."""
    done = subprocess.run(
        [sys.executable, "-m", "ia_bench.bench", *args], check=False, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_bench_sim_prints_rates_and_ratio():
    out = bench("sim", "--town", "town02", "--steps", "60", "--baseline-steps", "3", "--repeats", "1")
    assert "policy steps/s" in out and "ratio (World.step / highway-env)" in out


def test_bench_rl_prints_the_learner_actor_and_loop_lines_and_replay_memory():
    out = bench(
        "rl",
        "--scales",
        "smoke",
        "--quick",
        "--updates",
        "2",
        "--loop-s",
        "2",
        "--town",
        "town02",
        "apex.backend=process",
        "rl.learn_start=64",  # the loop lines' replay fills in one round of 25 steps an actor
        "apex.local_buffer=25",
        "apex.sync_every=25",
    )
    number = r"[\d.]+"
    assert re.search(
        rf"^learner updates/s \[smoke\]: {number} \(the paper's 8192 features: {number}, {number}x",
        out,
        re.MULTILINE,
    )
    assert re.search(rf"^actor env steps/s \[smoke\]: {number} \(1 actor, 1 envs", out, re.MULTILINE)
    assert re.search(
        rf"^loop env steps/s \[smoke\]: {number} \(updates/s {number}, samples per env step {number}; backend process; "
        rf"inline, in turns: {number} steps/s",
        out,
        re.MULTILINE,
    )
    assert re.search(rf"frozen encoder, a batch of 1, fp32, 1 thread\(s\): torch {number} ms a frame", out)
    per_entry = 2 * 4 * 4 + 1 + 2 + 4 + 1  # speed and steer histories (float32), command, action, reward, terminal
    assert f"frozen: {8192 * 2 + per_entry:>9,}" in out  # fp16 features at the paper's grid
    assert f"explicit: {9 * 4 + per_entry:>9,}" in out  # the 9 affordances, fp32
    assert (
        f"dqn84: {4 * 84 * 84 + per_entry:>9,}" in out
        and f"dqn: {4 * 288 * 288 * 3 + per_entry:>9,}  (60.6x frozen)" in out
    )


def test_bench_eval_prints_the_bagging_overhead():
    out = bench(
        "eval",
        "evaluate.episodes_per_worker=2",  # an app override: the lockstep the bench times is the config's
        "--scales",
        "smoke",
        "--decisions",
        "5",
        "--repeats",
        "1",
        "--town",
        "town02",
    )
    overhead = [line for line in out.splitlines() if line.strip().startswith("bagging overhead:")]
    assert len(overhead) == 1 and overhead[0].strip().endswith("%")
    (in_lockstep,) = [line for line in out.splitlines() if line.strip().startswith("in lockstep (2 episodes)")]
    assert in_lockstep.strip().endswith("%")
    assert "protocol env steps/s with the bagged agent" in out
    (lockstep,) = [line for line in out.splitlines() if "env steps/s of 2 episodes one at a time:" in line]
    assert "in lockstep:" in lockstep and lockstep.strip().endswith(")")


@pytest.mark.skipif(not quantization_installed(), reason="needs OpenVINO and NNCF")
def test_the_benches_random_encoder_has_its_int8_model_where_the_config_runs_int8(tmp_path):
    """The mini scale's `auto` is int8 on a CPU without bf16: `bench eval`'s agent must find the
    quantized model its encoder runs, as `bench rl`'s does."""
    int8, fp32 = tmp_path / "int8" / "encoder.pt", tmp_path / "fp32" / "encoder.pt"
    for path in (int8, fp32):
        path.parent.mkdir()
    save_random_encoder(int8, stage_config("smoke", "town02", int8, ("rl.encoder_precision=int8",)))
    encoder = frozen_encoder(int8, "int8")
    assert encoder.features(np.zeros((1, 4, 64, 64, 3), np.uint8)).shape == (1, encoder.state_size)
    save_random_encoder(fp32, stage_config("smoke", "town02", fp32))
    assert fp32.is_file() and not quantized_path(fp32).exists()


def test_bench_smoke_times_the_app_on_a_fresh_store():
    out = bench("smoke", "--no-beside", "stages=[]", "seed=2")  # a job of no stage: the timing, not the pipeline
    assert re.search(
        r"^smoke pipeline alone: [\d.]+ s \(python -m ia_bench stages=\[\] seed=2, fresh cache and store\)$",
        out,
        re.MULTILINE,
    )
    assert "beside" not in out


def test_bench_smoke_runs_started_together_fail_with_the_apps_error():
    failed = r"(?s)python -m ia_bench traffic.vehicles=-3 failed \(exit \d+\):.*traffic.vehicles: must be >= 0"
    with pytest.raises(SystemExit, match=failed):
        smoke.wall_s(2, ["traffic.vehicles=-3"])
