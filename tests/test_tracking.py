"""The MLflow store as jobs use it: created safely by whichever job comes first."""

from __future__ import annotations

import multiprocessing

from ia_bench.pipeline import tracking


def _first_touch(uri: str, barrier, results) -> None:
    barrier.wait()  # every job at once, on a store none has created
    try:
        results.put(tracking.experiment_id("ia_bench", uri))
    except Exception as error:  # noqa: BLE001 - the parent reports what any job died of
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
