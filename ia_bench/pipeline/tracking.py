"""MLflow: where the store is, one run per job, params/tags/metrics/artifacts.

The default store is an embedded SQLite file, ``mlflow.db`` in the directory the app is
launched from (never inside Hydra's per-job output folder), with artifacts in ``mlruns/``
beside it; ``mlflow ui --backend-store-uri sqlite:///mlflow.db`` run from the same place
browses it. ``MLFLOW_TRACKING_URI`` (or ``mlflow.tracking_uri`` in the config) overrides it.

Runs are tagged ``ia_bench.run``: ``job`` for a job (a multirun's jobs are children of its
``sweep`` run, see ``callbacks``), so that the report tells data from bookkeeping.
"""

from __future__ import annotations

import atexit
import contextlib
import fcntl
import hashlib
import json
import os
import shutil
import socket
import sqlite3
import subprocess
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import mlflow
import pandas as pd
import torch
from mlflow.exceptions import MlflowException
from omegaconf import DictConfig, OmegaConf

RUN_KIND = "ia_bench.run"
SQLITE = "sqlite:///"
JOB_KEY = "ia_bench.job_key"  # the tag of what makes a job's numbers (job_key)
CURVE = "curve_"  # the prefix of the evaluation's series over actor steps (curve_inters_pct, ...)
PRETRAIN_WALL = "pretrain_wall_s"  # the job's encoder's training seconds, summed over its segments
RL_WALL = "rl_wall_s"  # a curve's point's x in wall time (curve_rl_wall_s): the seconds of RL by its snapshot
SAMPLE_GRID = "samples.png"  # the supervised stage's root artifact: RGB | true | predicted labels
SERVED_FROM_CACHE = "ia_bench.served_from_cache"  # "true" on a job whose every stage was a cache hit


def tracking_uri(configured: str | None) -> str:
    return configured or os.environ.get("MLFLOW_TRACKING_URI") or f"{SQLITE}{Path.cwd().resolve() / 'mlflow.db'}"


def experiment_id(name: str, uri: str) -> str:
    """The experiment's id, creating it (artifacts beside a local SQLite store) if needed.
    A local SQLite store is first touched under a file lock beside it: two jobs started at once
    on a fresh store would otherwise race in MLflow's schema migration (measured: one died of
    ``duplicate column name``)."""
    with _store_lock(uri):
        mlflow.set_tracking_uri(uri)
        existing = mlflow.get_experiment_by_name(name)
        if existing is not None:
            return existing.experiment_id
        artifacts = None
        if uri.startswith(SQLITE):
            artifacts = (Path(uri.removeprefix(SQLITE)).parent / "mlruns").resolve().as_uri()
        try:
            return mlflow.create_experiment(name, artifact_location=artifacts)
        except MlflowException:  # a job on another machine created it first
            existing = mlflow.get_experiment_by_name(name)
            if existing is None:
                raise
            return existing.experiment_id


@contextmanager
def _store_lock(uri: str) -> Iterator[None]:
    if not uri.startswith(SQLITE):
        yield
        return
    database = Path(uri.removeprefix(SQLITE))
    database.parent.mkdir(parents=True, exist_ok=True)
    with open(database.with_name(database.name + ".lock"), "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def flatten(tree: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(tree, dict):
        out: dict[str, Any] = {}
        for key, value in tree.items():
            out.update(flatten(value, f"{prefix}{key}."))
        return out
    return {prefix[:-1]: tree}


def git_commit() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True, cwd=Path(__file__).parent
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def job_key(cfg: DictConfig) -> str:
    """What makes a job's numbers: its resolved config without where it logs (``mlflow``).
    A job run again (a cached rerun, a resumed kill) has the same key: the report counts one."""
    resolved = OmegaConf.to_container(cfg, resolve=True)
    resolved.pop("mlflow", None)
    return hashlib.sha256(json.dumps(resolved, sort_keys=True, default=str).encode()).hexdigest()[:16]


def process_tags() -> dict[str, str]:
    """Where a run's process lives (its host and pid), for ``end_stale_runs``."""
    return {"host": socket.gethostname(), "pid": str(os.getpid())}


def end_stale_runs(experiment: str, tag: str, value: str) -> list[str]:
    """Mark KILLED the RUNNING runs tagged ``tag`` = ``value`` whose process on this host is
    gone: a job or a sweep killed with SIGKILL, or with the session of its machine, never ends
    its run. A run still alive, or on another host, is left."""
    client, stale = mlflow.MlflowClient(), []
    running = client.search_runs([experiment], f"tags.`{tag}` = '{value}' and attributes.status = 'RUNNING'")
    for run in running:
        tags = run.data.tags
        if tags.get("host") == socket.gethostname() and tags.get("pid", "").isdigit() and not _alive(int(tags["pid"])):
            client.set_tag(run.info.run_id, "error", f"killed: its process {tags['pid']} died without ending the run")
            client.set_terminated(run.info.run_id, "KILLED")
            stale.append(run.info.run_id)
    return stale


def tag_served_from_cache(run_id: str) -> None:
    """Tag whether every stage of the run found its entry in the cache (``cache_<stage>``: hit)."""
    client = mlflow.MlflowClient()
    stages = {k: v for k, v in client.get_run(run_id).data.tags.items() if k.startswith("cache_")}
    client.set_tag(run_id, SERVED_FROM_CACHE, str(bool(stages) and all(v == "hit" for v in stages.values())).lower())


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process of that number
        return True
    return True


def eval_suite(cfg: DictConfig) -> str:
    """What the job's evaluation drives: the urban suite, or the CARLA benchmark in its town."""
    e = cfg.evaluate
    if e.get("benchmark"):
        return f"{e.benchmark}_{e.benchmark_town or cfg.town.name}"
    return str(e.suite or cfg.town.name)


def log_config(cfg: DictConfig, choices: dict[str, str]) -> None:
    """Params: the resolved config flattened. Tags: the group choices, seed, git commit, the RL
    phase's towns (sorted, comma-joined), the evaluation suite and weathers: the report's axes; and
    torch's thread count, since a job repeats its numbers for a given seed and thread count only
    (CPU kernels sum in another order with other thread counts)."""
    resolved = OmegaConf.to_container(cfg, resolve=True)
    params = {k: str(v)[:6000] for k, v in flatten(resolved).items() if not k.startswith("mlflow.")}
    mlflow.log_params(params)
    tags = {k: str(v) for k, v in choices.items() if not k.startswith("hydra")}
    tags.update(
        {
            "seed": str(cfg.seed),
            "git_commit": git_commit(),
            RUN_KIND: "job",
            JOB_KEY: job_key(cfg),
            **process_tags(),
            "train_towns": ",".join(sorted(cfg.get("train_towns") or [cfg.town.name])),
            "eval_suite": eval_suite(cfg),
            "eval_weathers": str(cfg.evaluate.weathers),
            "torch_threads": str(torch.get_num_threads()),
        }
    )
    mlflow.set_tags(tags)
    mlflow.log_text(OmegaConf.to_yaml(cfg, resolve=True), "config.yaml")


class NotAStore(ValueError):
    """A tracking URI that names no MLflow store (a missing, empty or foreign file)."""


def check_store(uri: str) -> None:
    """A :class:`NotAStore` unless ``uri`` names an MLflow store: for a local SQLite file, one
    with MLflow's tables (read without writing: MLflow would migrate an empty file into a store)."""
    if not uri.startswith(SQLITE):
        return
    path = Path(uri.removeprefix(SQLITE))
    if not path.is_file():
        raise NotAStore(f"no MLflow store at {uri} (set --tracking-uri or MLFLOW_TRACKING_URI)")
    try:
        with contextlib.closing(sqlite3.connect(f"file:{path}?mode=ro", uri=True)) as db:
            tables = {row[0] for row in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    except sqlite3.DatabaseError as error:
        raise NotAStore(f"{path}: not an MLflow store ({error})") from None
    missing = sorted({"alembic_version", "experiments", "runs"} - tables)
    if missing:
        raise NotAStore(f"{path}: not an MLflow store (no {', '.join(missing)} table{'s' * (len(missing) > 1)})")


class Store:
    """Reading an MLflow store, for the report (which must not import mlflow itself): its
    experiments, their runs as MLflow's DataFrame, a run's metric series and artifacts, read
    from a copy of a local SQLite store (never written); and, when asked, logging a folder back
    as a run's artifacts."""

    def __init__(self, uri: str):
        check_store(uri)
        self.uri, self.read_uri = uri, uri
        # read from a consistent copy (SQLite's backup): MLflow never writes the store itself
        if uri.startswith(SQLITE):
            folder = tempfile.mkdtemp(prefix="ia_bench-store-")
            atexit.register(shutil.rmtree, folder, ignore_errors=True)  # at exit: MLflow's clients outlive this object
            copy = Path(folder) / "mlflow.db"
            with (
                contextlib.closing(sqlite3.connect(f"file:{uri.removeprefix(SQLITE)}?mode=ro", uri=True)) as source,
                contextlib.closing(sqlite3.connect(copy)) as target,
            ):
                source.backup(target)
            self.read_uri = f"{SQLITE}{copy}"
        self.client = mlflow.MlflowClient(self.read_uri)

    def experiments(self) -> dict[str, str]:
        """{name: id} of every experiment."""
        return {e.name: e.experiment_id for e in self.client.search_experiments()}

    def runs(self, experiment_ids: list[str]) -> pd.DataFrame:
        """Every run of the experiments, one row each: ``run_id``, ``status``, ``start_time``,
        ``experiment_id``, ``tags.<name>``, ``params.<name>``, ``metrics.<name>`` (final values)."""
        mlflow.set_tracking_uri(self.read_uri)  # search_runs' pandas form reads the global store
        return mlflow.search_runs(experiment_ids=experiment_ids, output_format="pandas")

    def metric_history(self, run_id: str, key: str) -> list[tuple[int, float, int]]:
        """A run's metric series: (step, value, timestamp in ms) per logged point."""
        return [(m.step, m.value, m.timestamp) for m in self.client.get_metric_history(run_id, key)]

    def artifact(self, run_id: str, path: str, folder: Path) -> Path | None:
        """Download one root artifact of a run into ``folder``; None when the run has none of that name."""
        if path not in {a.path for a in self.client.list_artifacts(run_id)}:
            return None
        return Path(
            mlflow.artifacts.download_artifacts(
                run_id=run_id, artifact_path=path, dst_path=str(folder), tracking_uri=self.read_uri
            )
        )

    def log_artifacts(self, run_id: str, folder: Path, artifact_path: str) -> None:
        """The one write (``--log-to-mlflow``), through a client of its own."""
        mlflow.MlflowClient(self.uri).log_artifacts(run_id, str(folder), artifact_path=artifact_path)
