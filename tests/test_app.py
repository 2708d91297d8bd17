"""The Hydra app end to end: a real run into a real SQLite MLflow store; bad configs."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import mlflow
import pytest

from ia_bench.pipeline import termination
from ia_bench.rl.spec import AgentSpec

ROOT = Path(__file__).resolve().parents[1]
# The smallest dataset a whole pipeline trains on: two 10-step episodes of town02, no test towns.
TINY_DATASET = (
    "dataset.towns=[town02]",
    "dataset.test_towns=[]",
    "dataset.shards=1",
    "dataset.episodes_per_shard=2",
    "dataset.episode_steps=10",
    "dataset.warmup_steps=5",
    "dataset.validation_every=2",
    "dataset.workers=1",
)


def app(cwd: Path, *overrides: str, env: dict | None = None, timeout: int = 300) -> subprocess.CompletedProcess:
    environment = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"} | (env or {})
    return subprocess.run(
        [sys.executable, "-m", "ia_bench", *overrides],
        cwd=cwd,
        env=environment,
        check=False,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_drive_job_logs_a_summary_and_its_video_to_the_default_store(tmp_path):
    done = app(
        tmp_path,
        "stages=[drive]",
        "town=town02",
        "traffic.vehicles=20",
        "seed=3",
        "drive.video=true",
        "drive.video_s=5",
        env={"OMP_NUM_THREADS": "1"},
    )
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "mlflow.db").is_file() and (tmp_path / "mlruns").is_dir()
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    runs = mlflow.search_runs(experiment_names=["ia_bench"])
    assert len(runs) == 1
    run = runs.iloc[0]
    assert run["status"] == "FINISHED"
    assert run["tags.town"] == "town02" and run["tags.traffic"] == "default" and run["tags.seed"] == "3"
    assert run["tags.torch_threads"] == "1"  # a job's numbers repeat for a seed and a thread count
    assert run["params.traffic.vehicles"] == "20"
    assert run["metrics.inters_pct"] == 100.0 and run["metrics.tl_pct"] == 100.0 and run["metrics.red_lights"] == 0.0
    assert run["metrics.sim_steps_per_s"] > 0 and run["metrics.distance_m"] > 300
    artifacts = {a.path for a in mlflow.MlflowClient().list_artifacts(run["run_id"])}
    assert {"config.yaml", "drive_records.csv", "drive.mp4"} <= artifacts
    videos = list((tmp_path / "mlruns").rglob("drive.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 10_000


@pytest.mark.parametrize(
    "override, message",
    [  # every field's check: tests/test_stages.py
        ("traffic.vehicles=-3", "traffic.vehicles: must be >= 0"),
        ("stages=[collect,pretrain] pretrain.epochs=three", "pretrain.epochs: expected an int"),
        ("stages=[drive] seed=abc", "seed: must be an integer >= 0, got 'abc'"),
    ],
)
def test_bad_config_fails_before_work_naming_the_field(tmp_path, override, message):
    done = app(tmp_path, *override.split())
    assert done.returncode != 0
    assert message in done.stderr and "Traceback" not in done.stderr
    assert not (tmp_path / "mlflow.db").exists()


def test_a_failing_job_of_a_multirun_is_recorded_and_the_others_go_on(tmp_path):
    """...in the store that MLFLOW_TRACKING_URI names, as on a cluster."""
    store = tmp_path / "elsewhere.db"
    done = app(
        tmp_path,
        "-m",
        "stages=[drive]",
        "traffic.vehicles=-3,5",
        "town=town02",
        "drive.scenarios=[1]",
        env={"MLFLOW_TRACKING_URI": f"sqlite:///{store}"},
    )
    assert done.returncode != 0 and "traffic.vehicles: must be >= 0" in done.stderr
    assert store.is_file() and not (tmp_path / "mlflow.db").exists()
    mlflow.set_tracking_uri(f"sqlite:///{store}")
    runs = mlflow.search_runs(experiment_names=["ia_bench"]).set_index("params.traffic.vehicles")
    assert runs.loc["-3", "status"] == "FAILED" and "traffic.vehicles" in runs.loc["-3", "tags.error"]
    assert runs.loc["5", "status"] == "FINISHED" and runs.loc["5", "metrics.inters_pct"] > 0


def test_unknown_town_lists_the_options(tmp_path):
    done = app(tmp_path, "town=atlantis")
    assert done.returncode != 0 and "town05" in done.stderr


def test_supervised_phase_collects_once_and_trains_each_encoder(tmp_path):
    """stages=[collect,pretrain] at the smoke scale: one MLflow run per variant; the second
    variant (the random encoder: measured, never trained) finds the dataset and the unseen
    towns' test set in the cache (same keys)."""
    small = (
        "dataset.towns=[town02]",
        "dataset.shards=2",
        "dataset.episodes_per_shard=1",
        "dataset.episode_steps=20",
        "dataset.warmup_steps=5",
        "dataset.validation_every=2",
        "dataset.workers=1",
        "pretrain.epochs=1",
    )
    for variant in ("all", "random"):
        done = app(tmp_path, "stages=[collect,pretrain]", f"encoder={variant}", *small)
        assert done.returncode == 0, done.stderr
    assert len(list((tmp_path / ".ia_bench_cache" / "dataset").iterdir())) == 2  # training towns, unseen test towns
    assert len(list((tmp_path / ".ia_bench_cache" / "encoder").iterdir())) == 2
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    runs = mlflow.search_runs(experiment_names=["ia_bench"])
    assert sorted(runs["tags.encoder"]) == ["all", "random"] and runs["tags.dataset_key"].nunique() == 1
    assert runs.set_index("tags.encoder").loc[["all", "random"], "tags.cache_collect"].tolist() == ["built", "hit"]
    assert runs["tags.test_dataset_key"].nunique() == 1 and runs["metrics.test_miou_static"].notna().all()
    assert runs["tags.encoder_key"].nunique() == 2 and runs["tags.pretrain_precision"].eq("fp32").all()
    wall = runs.set_index("tags.encoder")["metrics.pretrain_wall_s"]
    assert wall["all"] > 0 and wall["random"] == 0  # the encoder's training seconds; the random one has none
    for run_id in runs["run_id"]:
        assert {"encoder.pt", "samples.png", "confusion.csv", "probes.npz"} <= {
            a.path for a in mlflow.MlflowClient().list_artifacts(run_id)
        }
    assert (
        runs["metrics.val_miou"].notna().all()
    )  # (these few frames give no probe two classes to score: tests/test_pretrain.py)
    # another test set: the trained encoder is measured again on it, not retrained
    checkpoint = next(
        p
        for p in (tmp_path / ".ia_bench_cache" / "encoder").glob("*/checkpoint.pt")
        if p.parent.name == runs.set_index("tags.encoder").loc["all", "tags.encoder_key"]
    )
    trained = checkpoint.stat().st_mtime_ns
    again = app(tmp_path, "stages=[collect,pretrain]", "encoder=all", *small, "dataset.test_shards=2")
    assert again.returncode == 0, again.stderr
    assert (
        "measured again (its test_* measures are of the test set" in again.stderr
        and checkpoint.stat().st_mtime_ns == trained
    )
    last = mlflow.search_runs(experiment_names=["ia_bench"], order_by=["start_time DESC"]).iloc[0]
    assert last["tags.cache_pretrain"] == "remeasured" and last["tags.test_dataset_key"] not in set(
        runs["tags.test_dataset_key"]
    )
    assert last["metrics.test_miou_static"] != runs.set_index("tags.encoder").loc["all", "metrics.test_miou_static"]


def test_pretrain_without_a_dataset_says_so(tmp_path):
    done = app(tmp_path, "stages=[pretrain]", "dataset.towns=[town02]")
    assert done.returncode != 0 and "not collected yet" in done.stderr and "Traceback" not in done.stderr


def test_the_whole_pipeline_trains_evaluates_and_logs_to_mlflow(tmp_path):
    """stages=[collect,pretrain,train,evaluate] at the smoke scale with the random encoder (never
    trained): the agent's rounds, its snapshots as artifacts, the protocol's rows, and a rerun
    that finds the agent finished."""
    small = (
        "encoder=random",
        "town=town02",
        *TINY_DATASET,
        "rl.steps=400",
        "rl.encoder_precision=auto",
    )
    done = app(
        tmp_path,
        "stages=[collect,pretrain,train,evaluate]",
        "actions=steer9",
        "reward=no_angle",
        "world.eval_timeout_s=15",
        *small,
    )
    assert done.returncode == 0, done.stderr
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    run = mlflow.search_runs(experiment_names=["ia_bench"]).iloc[0]
    assert (
        run["tags.actions"] == "steer9"
        and run["tags.reward"] == "no_angle"
        and run["params.world.reward.angle_term"] == "False"
    )
    assert run["metrics.train_actor_steps"] == 400 and run["metrics.replay_size"] > 200
    resolved = AgentSpec(encoder_precision="auto").encoder_precision  # int8 on an AVX2 CPU, where OpenVINO is
    assert run["params.rl.encoder_precision"] == "auto" and run["tags.rl_encoder_precision"] == resolved
    history = mlflow.MlflowClient().get_metric_history(run["run_id"], "replay_size")
    assert [m.step for m in history] == list(range(100, 401, 100))
    snapshots = {a.path for a in mlflow.MlflowClient().list_artifacts(run["run_id"], "snapshots")}
    assert snapshots == {"snapshots/snapshot-000000000200.pt", "snapshots/snapshot-000000000400.pt"}
    # the protocol's rows: the bagged agent, the expert and a random policy, each a CSV of its episodes
    evaluated = {a.path for a in mlflow.MlflowClient().list_artifacts(run["run_id"], "eval")}
    assert evaluated == {f"eval/{p}-town02.csv" for p in ("agent", "autopilot", "random")}
    assert run["metrics.autopilot_distance_m"] > run["metrics.random_distance_m"] and run["metrics.agent_episodes"] == 1
    assert 0 <= run["metrics.agent_inters_pct"] <= 100 and run["tags.eval_suite_town02"] == "v1"
    again = app(tmp_path, "stages=[train]", "actions=steer9", "reward=no_angle", *small)  # cached: nothing to redo
    assert again.returncode == 0, again.stderr
    assert "train:" in again.stderr and len(list((tmp_path / ".ia_bench_cache" / "agent").iterdir())) == 1


def test_a_pixel_baseline_skips_the_supervised_phase_and_trains_from_images(tmp_path):
    """encoder=dqn84 (Figure 7): nothing to pretrain, no encoder needed; its replay holds frames."""
    done = app(tmp_path, "stages=[pretrain,train]", "encoder=dqn84", "town=town02", "rl.steps=200")
    assert done.returncode == 0, done.stderr
    assert "pretrain: skipped, encoder=dqn84 has no supervised phase" in done.stderr
    assert not (tmp_path / ".ia_bench_cache" / "encoder").exists()
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    run = mlflow.search_runs(experiment_names=["ia_bench"]).iloc[0]
    assert run["tags.encoder"] == "dqn84" and run["metrics.train_actor_steps"] == 200
    assert run["metrics.replay_bytes_per_transition"] > 4 * 84 * 84


def test_train_without_an_encoder_says_so(tmp_path):
    done = app(tmp_path, "stages=[train]")
    assert done.returncode != 0 and "not trained yet" in done.stderr and "Traceback" not in done.stderr


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")  # the dropped exception, as expected
def test_a_sigterm_whose_exception_python_drops_is_raised_again_at_the_next_check(sigterm_handler):
    """A signal handler's exception raised inside a finaliser is printed ("Exception ignored")
    and dropped by Python: the job would go on after a kill. ``termination.check``, which each
    stage's loop calls, raises it again."""

    class Finalised:
        def __del__(self):
            os.kill(os.getpid(), signal.SIGTERM)  # the handler runs here, inside the finaliser

    termination.check()  # no SIGTERM yet: nothing raised
    Finalised()  # finalised at once: its Terminated is dropped
    with pytest.raises(termination.Terminated):
        termination.check()


def test_a_run_is_named_by_its_overridden_choices_and_seed():
    from ia_bench.pipeline.app import run_name

    choices = {"encoder": "notl", "scale": "smoke", "town": "town05"}
    assert (
        run_name(["encoder=notl", "seed=2", "dataset.shards=1", "scale=smoke"], choices)
        == "encoder=notl seed=2 scale=smoke"
    )
    assert run_name(["rl.steps=400"], choices) == "defaults"
