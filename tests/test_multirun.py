"""The mission's command, ``python -m ia_bench -m encoder=notl,noseg,all seed=1,2,3``, for real
on two encoders and two seeds at a still smaller scale than smoke: first on the joblib launcher
with 2 parallel jobs sharing one cache and one SQLite store, then repeated on the basic
launcher, all from the cache."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import mlflow
import pandas as pd
import pytest
from test_app import TINY_DATASET, app

from ia_bench.rl.snapshots import trained_steps

TINY = (
    "town=town02",
    *TINY_DATASET,
    "pretrain.epochs=1",
    "rl.steps=300",
    "rl.snapshot_every=100",
    "evaluate.timeout_s=10",
    "evaluate.policies=[agent]",
)
SWEEP = ("-m", "encoder=notl,all", "seed=1,2", *TINY)
METRICS = [f"metrics.agent_{m}" for m in ("inters_pct", "tl_pct", "ped_pct", "osc_deg", "distance_m")]


def runs_of(store, experiment: str) -> tuple[pd.DataFrame, pd.Series]:
    mlflow.set_tracking_uri(f"sqlite:///{store}")
    runs = mlflow.search_runs(experiment_names=[experiment])
    kind = runs["tags.ia_bench.run"]
    ((_, parent),) = runs[kind == "sweep"].iterrows()
    return runs[kind == "job"].sort_values(["tags.encoder", "tags.seed"]).reset_index(drop=True), parent


def test_the_sweep_in_parallel_then_again_from_the_cache(tmp_path):
    built = app(
        tmp_path, *SWEEP, "hydra/launcher=joblib", "hydra.launcher.n_jobs=2", "mlflow.experiment=parallel", timeout=600
    )
    assert built.returncode == 0, built.stderr
    assert "database is locked" not in built.stderr + built.stdout
    jobs, parent = runs_of(tmp_path / "mlflow.db", "parallel")
    # four finished jobs, children of the sweep's run, each with the protocol's metrics
    assert len(jobs) == 4 and (jobs["status"] == "FINISHED").all()
    assert set(zip(jobs["tags.encoder"], jobs["tags.seed"])) == {(e, s) for e in ("notl", "all") for s in ("1", "2")}
    assert (jobs["tags.mlflow.parentRunId"] == parent["run_id"]).all() and parent["status"] == "FINISHED"
    assert (
        "encoder=notl,all" in parent["tags.sweep_command"] and "hydra/launcher=joblib" in parent["tags.sweep_command"]
    )
    assert parent["tags.mlflow.runName"].startswith("sweep ") and "encoder=notl,all" in parent["tags.mlflow.runName"]
    assert all(
        f"encoder={e}" in name and f"seed={s}" in name and "dataset." not in name  # by their overridden choices
        for name, e, s in zip(jobs["tags.mlflow.runName"], jobs["tags.encoder"], jobs["tags.seed"])
    )
    assert (jobs["tags.ia_bench.served_from_cache"] == "false").all()
    # TL and Ped. are NaN ("NA" in the paper) for an episode that met no light or pedestrian
    assert set(METRICS) <= set(jobs.columns)
    assert jobs[["metrics.agent_inters_pct", "metrics.agent_osc_deg", "metrics.agent_distance_m"]].notna().all().all()
    # the dataset was collected once, each encoder trained once (whatever the RL seed), each agent once
    cache = tmp_path / ".ia_bench_cache"
    assert [len(list((cache / stage).iterdir())) for stage in ("dataset", "encoder", "agent", "evaluation")] == [
        1,
        2,
        4,
        4,
    ]
    assert jobs["tags.dataset_key"].nunique() == 1 and jobs["tags.encoder_key"].nunique() == 2
    assert (jobs["tags.cache_collect"] == "hit").sum() == 3 and (jobs["tags.cache_pretrain"] == "hit").sum() == 2
    assert (jobs["tags.cache_train"] == "built").all()

    again = app(tmp_path, *SWEEP, "mlflow.experiment=repeat")
    assert again.returncode == 0, again.stderr
    repeat, _ = runs_of(tmp_path / "mlflow.db", "repeat")
    for stage in ("collect", "pretrain", "train", "evaluate"):
        assert (repeat[f"tags.cache_{stage}"] == "hit").all(), stage
    assert (repeat["tags.ia_bench.served_from_cache"] == "true").all() and repeat[
        "tags.ia_bench.job_key"
    ].tolist() == jobs["tags.ia_bench.job_key"].tolist()
    assert not any(
        unit in again.stderr for unit in ("batch/s", "s/batch", "step/s", "s/step", "episode/s", "s/episode")
    )  # no bar: nothing ran
    pd.testing.assert_frame_equal(repeat[METRICS], jobs[METRICS])  # the same numbers, read from the cache


def started(cwd, overrides: list[str]) -> subprocess.Popen:
    """The app running in ``cwd`` on its default store there, its stderr piped."""
    environment = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    return subprocess.Popen(
        [sys.executable, "-m", "ia_bench", *overrides],
        cwd=cwd,
        env=environment,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )


def sigterm_once(
    tmp_path,
    appears: str,
    overrides: list[str],
    wait: float,
    settle: float,
    exit_within: float,
    signum: int = signal.SIGTERM,
):
    """Start the app, send it ``signum`` ``settle`` s after the cache holds a path matching
    ``appears``, and wait at most ``exit_within`` s for it to end: (the process, its stderr)."""
    process = started(tmp_path, overrides)
    deadline = time.monotonic() + wait
    while not list((tmp_path / ".ia_bench_cache").glob(appears)) and time.monotonic() < deadline:
        assert process.poll() is None, process.stderr.read()
        time.sleep(0.2)
    time.sleep(settle)
    process.send_signal(signum)
    _, stderr = process.communicate(timeout=exit_within)
    return process, stderr


@pytest.mark.parametrize(
    "signum",
    # SIGKILL's rerun marks and its resume from a periodic checkpoint are in the default suite
    # already (the collect and pretrain stages' SIGKILL test, test_rl's resumed run): ~45 s more
    [signal.SIGTERM, pytest.param(signal.SIGKILL, marks=pytest.mark.slow)],
)
def test_a_job_killed_in_the_train_stage_resumes_from_its_checkpoint(tmp_path, signum):
    """SIGTERM (or SIGKILL) once the agent has trained a while: the run ends KILLED (SIGKILL: the
    job cannot say so; its rerun marks it); the same command then finds the dataset and encoder
    done, resumes the agent and finishes it. A SIGTERM checkpoints where it stopped, before any
    periodic checkpoint was due; a SIGKILL resumes from the last periodic one."""
    if signum == signal.SIGTERM:
        appears, every = "agent/*/snapshot-*.pt", ["rl.checkpoint_every=100000"]
    else:
        appears, every = "agent/*/checkpoint.pt", ["rl.checkpoint_every=100"]
    overrides = ["stages=[collect,pretrain,train]", *TINY, "rl.steps=600", *every]
    process, stderr = sigterm_once(tmp_path, appears, overrides, wait=240, settle=0.0, exit_within=60, signum=signum)
    if signum == signal.SIGTERM:
        assert process.returncode == 143 and "train: SIGTERM" in stderr and "Traceback" not in stderr, stderr[-3000:]
    else:
        assert process.returncode == -signal.SIGKILL
    killed_at = trained_steps(next((tmp_path / ".ia_bench_cache").glob("agent/*")))
    assert (100 if signum == signal.SIGTERM else 1) <= killed_at < 600  # SIGTERM: at or past its first snapshot

    resumed = app(tmp_path, *overrides)
    assert resumed.returncode == 0, resumed.stderr
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    first, second = mlflow.search_runs(experiment_names=["ia_bench"], order_by=["start_time ASC"]).to_dict("records")
    assert first["status"] == "KILLED"
    assert (
        first["tags.error"] == "train: SIGTERM"
        if signum == signal.SIGTERM
        else "died without ending the run" in first["tags.error"]
    )
    if signum == signal.SIGTERM:  # the cache tags say what that run did: the agent it was building is not finished
        assert (first["tags.cache_collect"], first["tags.cache_train"]) == ("built", "built, killed")
    assert second["status"] == "FINISHED" and second["metrics.train_actor_steps"] == 600
    assert (second["tags.cache_collect"], second["tags.cache_pretrain"], second["tags.cache_train"]) == (
        "hit",
        "hit",
        "resumed",
    )
    logged = [m.step for m in mlflow.MlflowClient().get_metric_history(second["run_id"], "replay_size")]
    assert logged[0] > killed_at and logged[-1] == 600  # the second run's rounds start where the checkpoint left off


def test_a_job_killed_in_the_evaluate_stage_stops_its_episode_workers(tmp_path):
    """SIGTERM while 2 worker processes drive the protocol's episodes: the job ends at once
    (KILLED, no records in the cache), not after the episodes still queued."""
    # 30 routes of 300-500 simulated s at ~1000 steps/s: ~75 s of work on 2 workers, so that the
    # SIGTERM, 5 s after the evaluation's cache entry appears, finds the first episodes running
    # and a job that waited for the queued ones would overrun exit_within (the smoke scale's
    # 60 s episodes would all be over before the SIGTERM comes)
    process, stderr = sigterm_once(
        tmp_path,
        "evaluation/*/.lock",
        [
            "stages=[evaluate]",
            "town=town02",
            "evaluate.policies=[autopilot]",
            "evaluate.highway=false",
            "evaluate.runs=30",
            "evaluate.workers=2",
            "evaluate.timeout_s=900",
        ],
        wait=120,
        settle=5.0,
        exit_within=20,
    )
    assert process.returncode == 143 and "evaluate: SIGTERM" in stderr and "Traceback" not in stderr
    assert not list((tmp_path / ".ia_bench_cache").glob("evaluation/*/records.csv"))
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    assert mlflow.search_runs(experiment_names=["ia_bench"])["status"].tolist() == ["KILLED"]


def test_a_job_killed_with_sigkill_in_the_evaluate_stage_resumes_at_its_next_episode(tmp_path):
    """SIGKILL once the evaluation has kept an episode's record: the same command drives only the
    episodes left, the killed run is marked KILLED, and the records are the whole protocol's."""
    command = [
        "stages=[evaluate]",
        "town=town02",
        "evaluate.policies=[autopilot]",
        "evaluate.highway=false",
        "evaluate.runs=4",
        "evaluate.workers=1",
        "evaluate.timeout_s=30",
    ]
    environment = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    process = subprocess.Popen(
        [sys.executable, "-m", "ia_bench", *command],
        cwd=tmp_path,
        env=environment,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 180
    while not any(p.stat().st_size for p in (tmp_path / ".ia_bench_cache").glob("evaluation/*/records.partial")):
        assert process.poll() is None and time.monotonic() < deadline
        time.sleep(0.1)
    process.kill()
    process.wait(timeout=30)
    resumed = app(tmp_path, *command)
    assert resumed.returncode == 0 and "resumed from its last checkpoint" in resumed.stderr, resumed.stderr[-2000:]
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    first, second = mlflow.search_runs(experiment_names=["ia_bench"], order_by=["start_time ASC"]).to_dict("records")
    assert first["status"] == "KILLED" and second["status"] == "FINISHED" and second["tags.cache_evaluate"] == "resumed"
    [records] = (tmp_path / ".ia_bench_cache").glob("evaluation/*/records.csv")
    assert sorted(pd.read_csv(records)["run"]) == [0, 1, 2, 3]


def kill_when_said(cwd, overrides: list[str], said: str, settle: float) -> subprocess.Popen:
    """Start the app and SIGKILL it ``settle`` s after its stderr says ``said``."""
    process = started(cwd, overrides)
    for line in process.stderr:
        if said in line:
            break
    else:
        raise AssertionError(f"the job ended (exit code {process.wait()}) without saying {said!r}")
    time.sleep(settle)
    process.kill()
    process.communicate(timeout=30)
    return process


def test_jobs_sigkilled_in_collect_then_in_pretrain_resume_to_the_uninterrupted_dataset(tmp_path):
    """SIGKILL as the collect stage begins, then (the same command again) as the pretrain stage
    begins: each rerun goes on from what the kill left; the shards are those of a collection
    never killed, and the killed runs end KILLED."""
    tiny = [o for o in TINY if not o.startswith("dataset.shards=")] + ["dataset.shards=2"]
    command = ["stages=[collect,pretrain]", *tiny]
    killed, whole = tmp_path / "killed", tmp_path / "whole"
    killed.mkdir(), whole.mkdir()
    for said in ("ia_bench: collect:", "ia_bench: pretrain:"):
        assert kill_when_said(killed, command, said, settle=0.5).returncode == -signal.SIGKILL
    resumed = app(killed, *command)
    assert resumed.returncode == 0, resumed.stderr
    done = app(whole, "stages=[collect]", *tiny)
    assert done.returncode == 0, done.stderr

    def shards(root):
        [manifest] = (root / ".ia_bench_cache").glob("dataset/*/manifest.json")
        return {k: v["sha256"] for k, v in json.loads(manifest.read_text())["shards"].items()}

    assert shards(killed) == shards(whole) and len(shards(whole)) == 2
    mlflow.set_tracking_uri(f"sqlite:///{killed / 'mlflow.db'}")
    runs = mlflow.search_runs(experiment_names=["ia_bench"], order_by=["start_time ASC"]).to_dict("records")
    assert [r["status"] for r in runs] == ["KILLED", "KILLED", "FINISHED"]
    assert all("died without ending the run" in r["tags.error"] for r in runs[:2])
    assert runs[2]["tags.cache_collect"] == "hit"  # the second run finished the dataset, wherever the first kill fell
    assert runs[2]["tags.cache_pretrain"] in ("built", "resumed") and runs[2]["metrics.val_miou"] >= 0.0
