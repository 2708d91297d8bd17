"""The Hydra app, its stages and MLflow tracking: the only room that imports hydra and mlflow."""

from ia_bench.pipeline import schema  # noqa: F401 - registers the specs' defaults before any composition
