"""The Hydra app, its stages and MLflow tracking: the only room that imports hydra and mlflow."""
