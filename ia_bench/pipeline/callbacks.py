"""Hydra callback: a multirun is one MLflow parent run, created before any job starts.

Creating the experiment here, in the launching process, is what keeps parallel jobs (joblib,
submitit, Ray) from racing to create it in a shared store. The parent run is tagged
``ia_bench.run=sweep`` with the exact command line; each job's run names it as its parent
(``mlflow.parentRunId``), found through the ``IA_BENCH_SWEEP_RUN`` environment variable that
the launchers' workers inherit. The parent ends FINISHED with the multirun, or FAILED when the
multirun stops on a failed job (Hydra then skips ``on_multirun_end``; an exit hook ends it),
or KILLED by the next multirun on its host if its process died without a word (SIGKILL, the end
of a machine's session).
"""

from __future__ import annotations

import atexit
import os
import shlex
import sys

from hydra.experimental.callback import Callback
from mlflow.tracking import MlflowClient
from omegaconf import DictConfig

from ia_bench.pipeline import tracking

SWEEP_RUN = "IA_BENCH_SWEEP_RUN"


def sweep_command() -> str:
    return "python -m ia_bench " + " ".join(shlex.quote(arg) for arg in sys.argv[1:])


class MlflowSweep(Callback):
    def __init__(self) -> None:
        self.client: MlflowClient | None = None
        self.run_id: str | None = None

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        uri = tracking.tracking_uri(config.mlflow.tracking_uri)
        experiment = tracking.experiment_id(config.mlflow.experiment, uri)
        self.client = MlflowClient(uri)
        tracking.end_stale_runs(experiment, tracking.RUN_KIND, "sweep")  # sweeps killed without a word
        name = kwargs.get("config_name") or "config"
        swept = " ".join(config.hydra.overrides.task)  # a sweep from the command line: its overrides name it
        run = self.client.create_run(
            experiment,
            run_name=f"sweep {swept}" if name == "config" and swept else f"sweep {name}",
            tags={
                tracking.RUN_KIND: "sweep",
                "sweep_name": name,
                "sweep_command": sweep_command(),
                "git_commit": tracking.git_commit(),
                **tracking.process_tags(),
            },
        )
        self.run_id = run.info.run_id
        os.environ[SWEEP_RUN] = self.run_id
        atexit.register(self._end, "FAILED")  # runs only if on_multirun_end did not
        print(f"ia_bench: sweep run {self.run_id} in experiment {config.mlflow.experiment!r} ({uri})", flush=True)

    def on_multirun_end(self, config: DictConfig, **kwargs) -> None:
        self._end("FINISHED")

    def _end(self, status: str) -> None:
        if self.run_id is None:
            return
        self.client.set_terminated(self.run_id, status)
        os.environ.pop(SWEEP_RUN, None)
        self.run_id = None
