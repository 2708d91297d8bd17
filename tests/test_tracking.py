"""The MLflow store as jobs use it: created safely by whichever job comes first, runs of killed
jobs ended, reruns told apart."""

from __future__ import annotations

import multiprocessing
import os
import socket
import subprocess
import sys

import mlflow
from test_app import app

from ia_bench.pipeline import tracking
from ia_bench.report import runs


def _first_touch(uri: str, barrier, results) -> None:
    barrier.wait()  # every job at once, on a store none has created
    try:
        results.put(tracking.experiment_id("ia_bench", uri))
    except Exception as error:
        results.put(repr(error))


def test_jobs_started_at_once_on_a_fresh_store_all_get_the_same_experiment(tmp_path):
    """Without the lock, 3 processes touching a fresh SQLite store at once died in MLflow's
    schema migration in 3 trials of 3 (``table runs already exists``, ``Online migration``)."""
    context, jobs = multiprocessing.get_context("fork"), 3
    barrier, results = context.Barrier(jobs), context.Queue()
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    processes = [context.Process(target=_first_touch, args=(uri, barrier, results)) for _ in range(jobs)]
    for process in processes:
        process.start()
    ids = [results.get(timeout=120) for _ in processes]
    for process in processes:
        process.join()
    assert len(set(ids)) == 1 and ids[0].isdigit(), ids


def _dead_pid() -> int:
    process = subprocess.Popen(["true"])
    process.wait()
    return process.pid


def test_a_killed_jobs_run_left_running_is_marked_killed_when_the_job_runs_again(tmp_path):
    experiment = tracking.experiment_id("ia_bench", f"sqlite:///{tmp_path / 'mlflow.db'}")
    client, host = mlflow.MlflowClient(), socket.gethostname()
    killed = client.create_run(
        experiment, tags={tracking.JOB_KEY: "k1", "host": host, "pid": str(_dead_pid())}
    ).info.run_id
    alive = client.create_run(
        experiment, tags={tracking.JOB_KEY: "k1", "host": host, "pid": str(os.getpid())}
    ).info.run_id
    elsewhere = client.create_run(experiment, tags={tracking.JOB_KEY: "k1", "host": "another", "pid": "1"}).info.run_id
    other_job = client.create_run(
        experiment, tags={tracking.JOB_KEY: "k2", "host": host, "pid": str(_dead_pid())}
    ).info.run_id
    assert tracking.end_stale_runs(experiment, tracking.JOB_KEY, "k1") == [killed]
    assert (
        client.get_run(killed).info.status == "KILLED"
        and "died without ending the run" in client.get_run(killed).data.tags["error"]
    )
    assert [client.get_run(r).info.status for r in (alive, elsewhere, other_job)] == ["RUNNING"] * 3


def test_a_sweep_whose_process_died_is_marked_killed_by_the_next_multirun(tmp_path):
    """A sweep's parent run left RUNNING by a process that died without a word (SIGKILL, the end
    of a machine's session) is ended KILLED when a multirun starts on the same host; one alive
    is left. Through the real app: its Hydra callback, a sweep of two jobs that compose only."""
    experiment = tracking.experiment_id("ia_bench", f"sqlite:///{tmp_path / 'mlflow.db'}")
    client, host = mlflow.MlflowClient(), socket.gethostname()
    sweep = {tracking.RUN_KIND: "sweep", "host": host}
    dead = client.create_run(experiment, tags={**sweep, "pid": str(_dead_pid())}).info.run_id
    alive = client.create_run(experiment, tags={**sweep, "pid": str(os.getpid())}).info.run_id
    done = app(tmp_path, "-m", "stages=[]", "seed=1,2")
    assert done.returncode == 0, done.stderr
    assert client.get_run(dead).info.status == "KILLED" and client.get_run(alive).info.status == "RUNNING"
    sweeps = client.search_runs([experiment], f"tags.`{tracking.RUN_KIND}` = 'sweep'")
    (new,) = [r for r in sweeps if r.info.run_id not in (dead, alive)]
    assert new.info.status == "FINISHED" and new.data.tags["host"] == host and new.data.tags["pid"].isdigit()


def test_a_rerun_served_from_the_cache_is_tagged_and_counted_once_by_the_report(tmp_path):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    experiment = tracking.experiment_id("ia_bench", uri)
    client = mlflow.MlflowClient()
    for stages in (
        {"cache_collect": "built", "cache_pretrain": "built"},
        {"cache_collect": "hit", "cache_pretrain": "hit"},
    ):
        run = client.create_run(
            experiment, tags={tracking.JOB_KEY: "k1", tracking.RUN_KIND: "job", "seed": "1", **stages}
        ).info.run_id
        client.log_metric(run, "agent_inters_pct", 50.0)
        tracking.tag_served_from_cache(run)
        client.set_terminated(run, "FINISHED")
    served = [
        r.data.tags[tracking.SERVED_FROM_CACHE]
        for r in client.search_runs([experiment], order_by=["attributes.start_time"])
    ]
    assert served == ["false", "true"]
    assert len(runs.load(uri, ["ia_bench"]).jobs) == 1  # one job, run twice


def test_two_app_jobs_started_at_once_on_a_fresh_store_both_finish_into_it(tmp_path):
    """The app itself, twice at once, on a store neither has created (the experiment, the
    schema): before the lock, one of two such jobs died in MLflow's migration
    (``duplicate column name: step``)."""
    command = [sys.executable, "-m", "ia_bench", "stages=[drive]", "town=town02", "world.eval_timeout_s=5"]
    environment = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"} | {"OMP_NUM_THREADS": "1"}
    jobs = [
        subprocess.Popen(
            [*command, f"seed={seed}"], cwd=tmp_path, env=environment, stdout=subprocess.PIPE, stderr=subprocess.PIPE
        )
        for seed in (1, 2)
    ]
    outcomes = []
    for job in jobs:
        _, err = job.communicate(timeout=300)
        outcomes.append((job.returncode, err.decode()))
    assert all(code == 0 for code, _ in outcomes), outcomes
    assert not any("OperationalError" in err or "database is locked" in err for _, err in outcomes)
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    finished = mlflow.search_runs(experiment_names=["ia_bench"])
    assert sorted(finished["tags.seed"]) == ["1", "2"] and (finished["status"] == "FINISHED").all()
