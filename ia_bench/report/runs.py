"""MLflow runs as one tidy DataFrame: one row per finished job, its ablation axes and final metrics.

The report never reads MLflow elsewhere (and reads it through ``pipeline.tracking.Store``, as
only the pipeline imports mlflow): tables and figures take :class:`Runs`. Sweep parent
runs (tag ``ia_bench.run=sweep``) are not data; they give the report its sweep commands and
the run its folder is logged back to. A job run more than once (tag ``ia_bench.job_key``: a
cached rerun of a sweep, a killed job resumed) counts once, by its latest finished run. Failed
jobs are skipped and counted, so a partial sweep
reports what finished and says what did not. Older runs lack ``train_towns`` and
``eval_suite``: a job then trained and was evaluated on its ``town``.
"""

from __future__ import annotations

import datetime
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from ia_bench.pipeline.tracking import CURVE, JOB_KEY, RUN_KIND, NotAStore, Store
from ia_bench.report.archive import RUN_COLUMNS, Archive

AXES = (
    "encoder",
    "reward",
    "actions",
    "town",
    "traffic",
    "camera",
    "apex",
    "scale",
    "train_towns",
    "eval_suite",
    "eval_weathers",
    "git_commit",
    "encoder_key",
)


TRAINING = ("episode_return", "loss")  # the RL rounds' series the training curves draw


def reported_series(key: str) -> bool:
    """Whether the report reads a metric's series (an archive keeps these only): the evaluation's
    curves (Figure 7, the stability table) and the training curves."""
    return key.startswith(CURVE) or key in TRAINING


class ReportError(Exception):
    """A request the store cannot answer (unknown experiment, no store): one line for the user."""


@dataclass
class Runs:
    """The selected experiments' runs: ``jobs`` (finished job runs: ``run_id``, ``experiment``,
    ``start_time``, ``seed``, ``rl_steps``, the :data:`AXES`, then the final metrics by bare
    name), ``parents`` (sweep runs) and the counts of jobs that did not finish. ``store`` is
    None when they come from an ``archive`` alone."""

    store: Store | None
    archive: Archive | None
    experiments: list[str]
    jobs: pd.DataFrame
    parents: pd.DataFrame
    failed: int
    unfinished: int
    archived: frozenset[str] = frozenset()  # the runs read from the archive (none the store holds)
    _histories: dict[tuple[str, str], pd.DataFrame] = field(default_factory=dict, repr=False)

    def history(self, run_id: str, key: str) -> pd.DataFrame:
        """A run's metric series (``step``, ``value``, ``timestamp``), fetched once."""
        if (run_id, key) not in self._histories:
            self._histories[run_id, key] = pd.DataFrame(
                self._source(run_id).metric_history(run_id, key), columns=["step", "value", "timestamp"]
            )
        return self._histories[run_id, key]

    def artifact(self, run_id: str, path: str, folder: Path) -> Path | None:
        """Download one root artifact of a run into ``folder``; None when the run has none of that name."""
        return self._source(run_id).artifact(run_id, path, folder)

    def _source(self, run_id: str) -> Store | Archive:
        """Where a run was read from: the store, unless only the archive holds it (Archive's docstring)."""
        return self.archive if run_id in self.archived else self.store


def load(uri: str, experiments: list[str] | None, archive: Path | None = None) -> Runs:
    """Every run of the named experiments (when None, every experiment that holds a run), from
    the store at ``uri`` and the runs archived in ``archive`` (when given: every run read from
    the store is archived there first; with no store at ``uri``, the archive alone is read)."""
    try:
        store = Store(uri)
    except NotAStore as error:
        if archive is None:
            raise ReportError(str(error)) from None
        store = None
    kept = Archive(archive) if archive is not None else None
    known = store.experiments() if store is not None else {}
    both = sorted(set(known) | set(kept.experiments() if kept is not None else {}))
    names = both if experiments is None else experiments
    unknown = [n for n in names if n not in both]
    if unknown:
        where = uri if kept is None else f"{uri if store is not None else 'no store'} or {kept.folder}"
        raise ReportError(f"no experiment named {', '.join(map(repr, unknown))} in {where} (known: {', '.join(both)})")
    unfit = [n for n in names if kept is not None and Path(n).name != n]  # a folder of the archive each
    if unfit:
        raise ReportError(f"experiment {unfit[0]!r}: a name that is not a plain folder name cannot be archived")
    name_of = {i: n for n, i in known.items()}
    ids = [known[n] for n in names if n in known]
    fresh = store.runs(ids) if ids else pd.DataFrame(columns=RUN_COLUMNS)  # no store: no experiment known
    if kept is not None and store is not None:
        kept.save(store, name_of, fresh, reported_series)
    fresh["experiment"] = fresh["experiment_id"].map(name_of)
    old = kept.runs(names) if kept is not None else pd.DataFrame(columns=RUN_COLUMNS)
    old = old[~old["run_id"].isin(fresh["run_id"])]  # a run in both counts as the store has it
    old["experiment"] = old["experiment_id"]
    raw = pd.concat([fresh, old], ignore_index=True)
    raw["start_time"] = pd.to_datetime(raw["start_time"], utc=True)
    if experiments is None:  # every experiment that holds a run (not MLflow's empty Default)
        names = [n for n in names if n in set(raw["experiment"])]
    sweep = _tag(raw, RUN_KIND) == "sweep"
    jobs, parents = raw[~sweep], raw[sweep]
    finished = jobs[jobs["status"] == "FINISHED"].sort_values(["start_time", "run_id"])
    key = _tag(finished, JOB_KEY).fillna(finished["run_id"])  # runs from before the tag: each its own
    finished = finished[~key.duplicated(keep="last")]  # a job run again (a cached rerun) counts once: its latest run
    return Runs(
        store,
        kept,
        names,
        _tidy(finished),
        _parents(parents),
        failed=int((jobs["status"] == "FAILED").sum()),
        unfinished=int((~jobs["status"].isin(["FINISHED", "FAILED"])).sum()),
        archived=frozenset(old["run_id"]),
    )


def _tag(raw: pd.DataFrame, name: str) -> pd.Series:
    return raw[f"tags.{name}"] if f"tags.{name}" in raw else pd.Series(pd.NA, index=raw.index, dtype="object")


def _param(raw: pd.DataFrame, name: str) -> pd.Series:
    column = f"params.{name}"
    return pd.to_numeric(raw[column], errors="coerce") if column in raw else pd.Series(float("nan"), index=raw.index)


def _tidy(raw: pd.DataFrame) -> pd.DataFrame:
    axes = pd.DataFrame({axis: _tag(raw, axis) for axis in AXES}, index=raw.index)
    axes["train_towns"] = axes["train_towns"].fillna(axes["town"])
    axes["eval_suite"] = axes["eval_suite"].fillna(axes["town"])
    axes["eval_weathers"] = axes["eval_weathers"].fillna("test")  # runs from before the option: the protocol's
    axes["scale"] = axes["scale"].fillna("unknown")
    head = pd.DataFrame(
        {
            "run_id": raw["run_id"],
            "experiment": raw["experiment"],
            "start_time": raw["start_time"],
            "seed": pd.to_numeric(_tag(raw, "seed"), errors="coerce").fillna(_param(raw, "seed")),
            "rl_steps": _param(raw, "rl.steps"),
        },
        index=raw.index,
    )
    metrics = raw[[c for c in raw.columns if c.startswith("metrics.")]].rename(
        columns=lambda c: c.removeprefix("metrics.")
    )
    tidy = pd.concat([head, axes, metrics], axis=1).reset_index(drop=True)
    # .copy(): one block, not MLflow's hundreds of columns
    return tidy.dropna(subset=["seed"]).astype({"seed": int}).copy()


def _parents(raw: pd.DataFrame) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "run_id": raw["run_id"],
            "experiment": raw["experiment"],
            "start_time": raw["start_time"],
            "sweep_name": _tag(raw, "sweep_name"),
            "sweep_command": _tag(raw, "sweep_command"),
        }
    ).reset_index(drop=True)


def metadata(runs: Runs) -> dict[str, str]:
    """What the report's first page says about where its numbers come from."""

    def unique(column: str) -> str:
        return ", ".join(sorted(runs.jobs[column].dropna().astype(str).unique())) or "none"

    commands = list(dict.fromkeys(runs.parents.sort_values("start_time")["sweep_command"].dropna()))  # each once
    return {
        "experiments": ", ".join(runs.experiments) or "none",
        "tracking URI": " + ".join(source.uri for source in (runs.store, runs.archive) if source is not None),
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "git commit(s)": unique("git_commit"),
        "scale(s)": unique("scale"),
        "town(s)": unique("town"),
        "runs": (
            f"{len(runs.jobs)} finished, {runs.failed} failed (skipped), {runs.unfinished} running or killed (skipped)"
        ),
        "sweep command(s)": "\n".join(commands) or "none recorded (no sweep parent run)",
    }


def log_report(runs: Runs, folder: Path) -> list[str]:
    """Log the report folder as artifacts (under ``report/``) of each experiment's latest sweep
    parent run in the store (an archived run is not the store's to write)."""
    logged = []
    parents = runs.parents[~runs.parents["run_id"].isin(runs.archived)]
    for _, latest in parents.sort_values("start_time").groupby("experiment").tail(1).iterrows():
        runs.store.log_artifacts(latest["run_id"], folder, "report")
        logged.append(latest["run_id"])
    return logged
