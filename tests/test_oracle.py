"""The RL design's test, independent of pixels: the oracle (``encoder=explicit``, the ground-truth
affordances) trained briefly at the mini scale crosses far more of town05's intersections than
a random policy. 102k steps: ~6k updates at the mini scale's one every 16 env steps (at 51k, half
of them, it crossed 6.7%); the whole test 5 min 22 s on 2 AVX2 cores (2026-12-24)."""

from __future__ import annotations

import mlflow
import pytest
from test_app import app


@pytest.mark.slow
def test_the_oracle_learns_to_cross_intersections_far_beyond_random(tmp_path):
    done = app(
        tmp_path,
        "stages=[train,evaluate]",
        "scale=mini",
        "encoder=explicit",
        "rl.steps=102000",
        "rl.snapshot_every=34000",
        "rl.checkpoint_every=34000",
        "evaluate.scenarios=[0,1,2]",
        "evaluate.runs=1",
        "evaluate.timeout_s=300",
        "evaluate.highway=false",
        "evaluate.policies=[agent,random]",
        timeout=1800,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    run = mlflow.search_runs(experiment_names=["ia_bench"]).iloc[0]
    assert run["metrics.random_inters_pct"] <= 10
    assert run["metrics.agent_inters_pct"] >= run["metrics.random_inters_pct"] + 40, run["metrics.agent_inters_pct"]
