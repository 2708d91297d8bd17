"""``python -m ia_bench``: compose ``conf/config.yaml`` and run the asked stages as one MLflow run."""

from __future__ import annotations

import sys

import hydra
import mlflow
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from ia_bench.pipeline import stages, tracking
from ia_bench.sim.spec import ConfigError, conf_dir


@hydra.main(version_base="1.3", config_path=str(conf_dir()), config_name="config")
def main(cfg: DictConfig) -> dict[str, float]:
    try:
        plan = stages.plan(cfg)  # every check before any work
    except ConfigError as err:
        print(f"ia_bench: config error: {err}", file=sys.stderr)
        sys.exit(2)
    choices = dict(HydraConfig.get().runtime.choices)
    uri = tracking.tracking_uri(cfg.mlflow.tracking_uri)
    experiment = tracking.experiment_id(cfg.mlflow.experiment, uri)
    name = "-".join(f"{k}={choices[k]}" for k in ("town", "traffic") if k in choices) + f"-seed={cfg.seed}"
    metrics: dict[str, float] = {}
    with mlflow.start_run(experiment_id=experiment, run_name=name):
        tracking.log_config(cfg, choices)
        for stage in plan:
            try:
                metrics.update(stage.run())
            except ConfigError as err:  # found only once the stage runs (e.g. more actors than Ray has CPUs)
                print(f"ia_bench: {stage.name}: {err}", file=sys.stderr)
                sys.exit(2)
    return metrics
