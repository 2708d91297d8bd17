"""Runs kept as text beside a report, so that its numbers outlive the MLflow store that made them.

A campaign spans sessions and machines, and its store (an SQLite file in the launch folder)
does not always survive them. ``python -m ia_bench.report --archive DIR`` writes every run it
reads from the store into DIR, one folder per run (``<experiment>/<run_id>/run.json``: its
status, start time, tags, params, final metrics and the series the report reads, plus the
artifacts it reads; the RL rounds' other series, ~2.5 MB a run, stay in the store), and reads
DIR's runs beside the store's: committed, DIR regenerates the report's CSVs on a fresh clone
with no store at all, and a later session's store adds its runs to those of the lost one. A
run in both counts as the store has it (it may have finished since).
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import pandas as pd

from ia_bench.pipeline.tracking import SAMPLE_GRID, Store

RUN_FILE = "run.json"
RUN_COLUMNS = ["run_id", "experiment_id", "status", "start_time"]  # of Store.runs, even with no run
ARTIFACTS = (SAMPLE_GRID,)  # the root artifacts the report reads (figures.samples)


class Archive:
    """A folder of archived runs, read as the report reads a :class:`Store` (the same methods,
    experiments named by themselves), and written from one."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.uri = f"archive {folder}"
        self._runs = {path.parent.name: path for path in sorted(folder.glob(f"*/*/{RUN_FILE}"))}
        self._read: dict[str, dict] = {}

    def experiments(self) -> dict[str, str]:
        """{name: name} of every experiment with an archived run."""
        return {path.parent.parent.name: path.parent.parent.name for path in self._runs.values()}

    def runs(self, experiment_ids: list[str]) -> pd.DataFrame:
        """The experiments' archived runs, in the columns of :meth:`Store.runs`."""
        rows = []
        for run_id, path in self._runs.items():
            if path.parent.parent.name not in experiment_ids:
                continue
            run = self._run(run_id)
            rows.append(
                {
                    "run_id": run_id,
                    "experiment_id": path.parent.parent.name,
                    "status": run["status"],
                    "start_time": pd.Timestamp(run["start_time_ms"], unit="ms", tz="UTC"),
                    **{f"tags.{k}": v for k, v in run["tags"].items()},
                    **{f"params.{k}": v for k, v in run["params"].items()},
                    **{f"metrics.{k}": v for k, v in run["metrics"].items()},
                }
            )
        return pd.DataFrame(rows, columns=None if rows else RUN_COLUMNS)

    def metric_history(self, run_id: str, key: str) -> list[tuple[int, float, int]]:
        """A run's metric series: (step, value, timestamp in ms) per logged point; a series the
        run logged but the archive did not keep is an error, not an empty curve."""
        run = self._run(run_id)
        if key not in run["history"] and key in run["metrics"]:
            raise KeyError(f"{self.folder}: run {run_id} logged {key!r}, a series the archive does not keep")
        return [tuple(point) for point in run["history"].get(key, [])]

    def artifact(self, run_id: str, path: str, folder: Path) -> Path | None:
        """A copy of one archived root artifact in ``folder``; None when the run has none of that name."""
        source = self._runs[run_id].parent / path
        return Path(shutil.copy(source, folder / path)) if source.is_file() else None

    def save(self, store: Store, experiments: dict[str, str], raw: pd.DataFrame, kept: Callable[[str], bool]) -> None:
        """Archive the store's runs in ``raw`` (a frame of :meth:`Store.runs`) under their
        experiments' names (``experiments``: {id: name}) with the series whose names ``kept``
        accepts, replacing what DIR held of them."""
        for row in raw.itertuples():
            run = store.client.get_run(row.run_id)
            folder = self.folder / experiments[row.experiment_id] / row.run_id
            folder.mkdir(parents=True, exist_ok=True)
            record = {
                "status": run.info.status,
                "start_time_ms": run.info.start_time,
                "tags": run.data.tags,
                "params": run.data.params,
                "metrics": run.data.metrics,
                "history": {
                    key: store.metric_history(row.run_id, key) for key in sorted(run.data.metrics) if kept(key)
                },
            }
            partial = folder / f"{RUN_FILE}.partial"  # renamed when whole: a killed report leaves no half a run
            partial.write_text(json.dumps(record, sort_keys=True, separators=(",", ":")) + "\n")
            partial.replace(folder / RUN_FILE)
            for name in ARTIFACTS:
                store.artifact(row.run_id, name, folder)
            self._runs[row.run_id] = folder / RUN_FILE
            self._read.pop(row.run_id, None)

    def _run(self, run_id: str) -> dict:
        if run_id not in self._read:
            self._read[run_id] = json.loads(self._runs[run_id].read_text())
        return self._read[run_id]
