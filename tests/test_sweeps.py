"""The paper's sweeps (``sweeps/``) expand, through Hydra's real launcher, to the jobs of their
table: run with ``stages=[]`` each job only composes its config and records it in MLflow."""

from __future__ import annotations

import mlflow
import pytest
from test_app import ROOT, TINY_DATASET, app

from ia_bench.evaluation.benchmark import BENCHMARKS
from ia_bench.evaluation.policies import POLICIES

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
    "table4_carla_benchmark": {
        ("eval_suite+eval_weathers", f"{b}_{t}+{w}")
        for b in ("corl2017", "nocrash")
        for t in ("town01", "town02")
        for w in ("train", "test")
    },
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
    if sweep == "figure7_curves":  # every eighth of the training
        assert (runs["params.evaluate.curve_at"] == str([k / 8 for k in range(1, 9)])).all()
    if sweep == "stability_seeds":  # the two points only, the last one the rows' own evaluation
        assert (runs["params.evaluate.curve_at"] == "[0.5, 1.0]").all()
        assert (runs["params.evaluate.curve_runs"] == runs["params.evaluate.runs"]).all()
    if sweep == "table4_carla_benchmark":  # trained in town01 under the train weathers, as the paper's
        assert (runs["tags.town"] == "town01").all() and (runs["params.camera.weathers"] == "train").all()


def test_the_carla_benchmark_sweep_trains_once_and_scores_every_task_in_both_towns(tmp_path):
    """A smoke run of Table 4's sweep, CoRL2017 under the train weathers: one agent trained in
    town01, then each town's tasks on their first route, the rows' success and episodes logged."""
    done = app(
        tmp_path,
        "-m",
        "--config-dir",
        str(ROOT / "sweeps"),
        "--config-name",
        "table4_carla_benchmark",
        "evaluate.benchmark=corl2017",
        "evaluate.weathers=train",
        "encoder=random",
        *TINY_DATASET,
        "dataset.towns=[town01]",
        "rl.steps=400",
        "evaluate.scenarios=[0]",
        "evaluate.benchmark_runs=1",
        "evaluate.timeout_s=30",
        env={"OMP_NUM_THREADS": "1"},
        timeout=600,
    )
    assert done.returncode == 0, done.stderr
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    runs = mlflow.search_runs(experiment_names=["table4_carla_benchmark"])
    runs = runs[runs["tags.ia_bench.run"] == "job"]
    assert sorted(runs["tags.eval_suite"]) == ["corl2017_town01", "corl2017_town02"]
    assert len(list((tmp_path / ".ia_bench_cache" / "agent").iterdir())) == 1  # trained once, evaluated twice
    for _, run in runs.iterrows():
        town = run["tags.eval_suite"].split("_")[1]
        artifacts = {a.path for a in mlflow.MlflowClient().list_artifacts(run["run_id"], "eval")}
        assert artifacts == {f"eval/{p}-corl2017_{t}_{town}.csv" for p in POLICIES for t in BENCHMARKS["corl2017"]}
        for task in BENCHMARKS["corl2017"]:
            assert 0 <= run[f"metrics.agent_corl2017_{task}_success_pct"] <= 100
            assert run[f"metrics.random_corl2017_{task}_episodes"] == 1
            # the expert arrives or runs out of the 30 s: never off the road, never in a collision
            prefix = f"metrics.autopilot_corl2017_{task}"
            assert run[f"{prefix}_success_pct"] + run[f"{prefix}_timeout_pct"] == 100
