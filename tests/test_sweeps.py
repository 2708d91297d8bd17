"""The paper's sweeps (``sweeps/``) expand, through Hydra's real launcher, to the jobs of their
table: run with ``stages=[]`` each job only composes its config and records it in MLflow."""

from __future__ import annotations

import mlflow
import pytest
from test_app import ROOT, app

SWEEPS = {
    "table1_encoders": {("encoder", e) for e in ("random", "noseg", "notl", "all")},
    "table2_reward_actions": {
        ("reward+actions", r)
        for r in ("full+steer27", "constant_speed+steer27", "no_angle+steer27", "full+derivative27", "full+steer9")
    },
    "table3_generalisation": {
        ("train_towns+eval_suite", f"{t}+{s}")
        for t in ("town05", "town02,town04,town05")
        for s in ("unseen_eu", "unseen_us")
    },
    "stability_seeds": {("encoder+seed", f"{e}+{s}") for e in ("notl", "noseg", "all") for s in range(1, 7)},
    "supplementary_temporal": {("encoder", e) for e in ("one_in_one_out", "four_in_one_out", "unet_skip", "all")},
    "figure7_curves": {("encoder", e) for e in ("all", "notl", "noseg", "random", "dqn84", "dqn", "resnet_scratch")},
}


@pytest.mark.parametrize("sweep", sorted(SWEEPS))
def test_each_sweep_file_launches_its_tables_jobs(tmp_path, sweep):
    done = app(tmp_path, "-m", "--config-dir", str(ROOT / "sweeps"), "--config-name", sweep, "stages=[]")
    assert done.returncode == 0, done.stderr
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    runs = mlflow.search_runs(experiment_names=[sweep])
    assert (runs["status"] == "FINISHED").all()
    (parent,) = runs.loc[runs["tags.ia_bench.run"] == "sweep", "run_id"]  # the sweep's own run, parent of its jobs
    runs = runs[runs["tags.ia_bench.run"] == "job"]
    assert (runs["tags.mlflow.parentRunId"] == parent).all()
    ((axis, expected),) = {(k, frozenset(v for _, v in SWEEPS[sweep])) for k, _ in SWEEPS[sweep]}
    got = runs[[f"tags.{name}" for name in axis.split("+")]].agg("+".join, axis=1)
    assert len(runs) == len(expected) and set(got) == expected
    if sweep in ("stability_seeds", "figure7_curves"):
        assert (runs["params.evaluate.curves"] == "True").all()
