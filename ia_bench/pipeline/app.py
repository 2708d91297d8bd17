"""``python -m ia_bench``: compose ``conf/config.yaml`` and run the asked stages as one MLflow run.

A config error (found before any work, or once a stage runs) ends a single job with its
message and exit status 2, never a traceback. In a multirun (``-m``) it fails that job only:
its MLflow run is recorded FAILED with the message as its ``error`` tag, the other jobs go
on, and Hydra reports the failure once they are done.

A job stopped by SIGTERM (``kill``, SLURM's time limit) or Ctrl-C ends its MLflow run KILLED
and exits 143 / 130; each stage's checkpoints stay in the cache, so the same command resumes.
"""

from __future__ import annotations

import os
import sys

import hydra
import mlflow
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

from ia_bench.config import ConfigError, conf_dir
from ia_bench.pipeline import stages, termination, tracking
from ia_bench.pipeline.callbacks import SWEEP_RUN
from ia_bench.sealed import CorruptFile


class JobFailed(Exception):
    """One job of a multirun failed on its config (the message says which field)."""


@hydra.main(version_base="1.3", config_path=str(conf_dir()), config_name="config")
def main(cfg: DictConfig) -> dict[str, float]:
    hydra_cfg = HydraConfig.get()
    choices = dict(hydra_cfg.runtime.choices)
    name = run_name(list(hydra_cfg.overrides.task), choices)
    multirun = hydra_cfg.mode == RunMode.MULTIRUN
    try:
        plan = stages.plan(cfg)  # every check before any work
    except ConfigError as err:
        if multirun:  # the failed job gets its own MLflow run
            with _job_run(cfg, name):
                tracking.log_config(cfg, choices)
                _fail(f"config error: {err}", multirun)
        _fail(f"config error: {err}", multirun)  # a single job: before anything is written
    metrics: dict[str, float] = {}
    termination.install()
    with _job_run(cfg, name) as run:
        tracking.log_config(cfg, choices)
        for stage in plan:
            try:
                metrics.update(stage.run())
                termination.check()  # a SIGTERM whose exception was dropped: no next stage
            except (
                ConfigError,
                CorruptFile,
            ) as err:  # found only once the stage runs (more actors than Ray has CPUs, a corrupt file)
                _fail(f"{stage.name}: {err}", multirun, stage.name)
            except (termination.Terminated, KeyboardInterrupt) as stop:
                _killed(stage.name, stop)
        tracking.tag_served_from_cache(run.info.run_id)
    return metrics


def run_name(overrides: list[str], choices: dict[str, str]) -> str:
    """What tells a job from the others: its overridden group choices and seed (``encoder=notl
    seed=2``), in the order given; ``defaults`` for none."""
    chosen = [o for o in overrides if o.split("=", 1)[0].lstrip("+~") in {*choices, "seed"}]
    return " ".join(chosen) or "defaults"


def _job_run(cfg: DictConfig, name: str) -> mlflow.ActiveRun:
    """The job's MLflow run: a child of the multirun's sweep run when there is one."""
    experiment = tracking.experiment_id(cfg.mlflow.experiment, tracking.tracking_uri(cfg.mlflow.tracking_uri))
    tracking.end_stale_runs(experiment, tracking.JOB_KEY, tracking.job_key(cfg))  # its earlier run, killed silently
    return mlflow.start_run(experiment_id=experiment, run_name=name, parent_run_id=os.environ.get(SWEEP_RUN))


def _killed(stage: str, stop: BaseException) -> None:
    how = "SIGTERM" if isinstance(stop, termination.Terminated) else "interrupted"
    print(
        f"ia_bench: {stage}: {how}; its last checkpoint is in the cache, the same command resumes",
        file=sys.stderr,
        flush=True,
    )
    mlflow.set_tag("error", f"{stage}: {how}")
    _unfinished(stage, "killed")
    mlflow.end_run("KILLED")
    sys.exit(143 if isinstance(stop, termination.Terminated) else 130)


def _unfinished(stage: str, how: str) -> None:
    """The stage's cache tag says what happened: an entry it was building or resuming, not finished."""
    tags = mlflow.get_run(mlflow.active_run().info.run_id).data.tags
    if tags.get(f"cache_{stage}") in ("built", "resumed", "repaired", "remeasured"):
        mlflow.set_tag(f"cache_{stage}", f"{tags[f'cache_{stage}']}, {how}")


def _fail(message: str, multirun: bool, stage: str | None = None) -> None:
    """End the job on a config error or a corrupt cache file: a single job exits with status 2; a
    multirun's job, inside its MLflow run, is recorded FAILED and fails alone (Hydra's sweeper goes
    on with the others)."""
    print(f"ia_bench: {message}", file=sys.stderr)
    if mlflow.active_run() is not None:  # the run says why it FAILED
        mlflow.set_tag("error", message)
        if stage is not None:
            _unfinished(stage, "failed")
    if not multirun:
        sys.exit(2)
    raise JobFailed(message) from None
