"""The report's figures: Figure 7 (Inters., TL and Ped. over training), the training curves, the supervised sample grid.

Figures are ``matplotlib.figure.Figure`` objects, never pyplot's global ones, so they render
headless (PNG through Agg) and a report's figures cannot leak into each other. Seeds of one
curve are drawn as their mean with a min-max band; with 2-3 seeds a std band would only
suggest a precision the data does not have.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import matplotlib.image
import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from ia_bench.camera.samples import LABEL_RGB
from ia_bench.pipeline.tracking import CURVE, PRETRAIN_WALL, RL_WALL, SAMPLE_GRID
from ia_bench.report.runs import TRAINING, Runs
from ia_bench.report.tables import DEFAULTS, scales, select
from ia_bench.vocab import SemanticClass

FROZEN = ("random", "notl", "noseg", "all", "one_in_one_out", "four_in_one_out", "unet_skip")
RL_ONLY = ("dqn84", "dqn", "resnet_scratch")  # Figure 7's encoders trained by RL alone (dashed)
UNSUPERVISED = ("random", "explicit", *RL_ONLY)  # no supervised phase (explicit: the ground truth): RL's hours alone
CONTROLS = (
    "explicit",
    "predicted",
    "predicted_conditional",
)  # not in the paper's figure: dotted, where they logged curves
CURVES = (
    ("inters_pct", "Inters. (%)"),
    ("tl_pct", "TL (%)"),
    ("ped_pct", "Ped. (%)"),
)  # the paper's figure: Inters. alone
VARIANT_AXES = ("encoder", "reward", "actions", "train_towns", "traffic")
HOURS = "hours of training (supervised, then RL)"
BINS = 50  # training curves are logged at irregular steps: averaged in this many bins of the run's length


def _series(runs: Runs, run_id: str, key: str) -> pd.DataFrame:
    """A run's series with one point per step (a resumed run may log a step twice: the last one counts)."""
    return runs.history(run_id, key).sort_values(["step", "timestamp"]).groupby("step").tail(1)[["step", "value"]]


def _latest_per_seed(jobs: pd.DataFrame) -> pd.DataFrame:
    return jobs.sort_values("start_time").groupby("seed").tail(1)


def _over_wall_time(runs: Runs, job: pd.Series, metric: str) -> pd.DataFrame:
    """A job's curve of ``metric`` with, as its ``step``, the hours of training its snapshots
    had had: its encoder's supervised phase (``pretrain_wall_s``; none for an encoder without
    one), then their RL (``curve_rl_wall_s``). Empty where either is unknown: an agent begun
    before its RL time was recorded, an encoder trained before its time was."""
    supervised_s = 0.0 if job["encoder"] in UNSUPERVISED else job.get(PRETRAIN_WALL, np.nan)
    if pd.isna(supervised_s):
        return pd.DataFrame({"step": [], "value": []})
    values = _series(runs, job["run_id"], f"{CURVE}{metric}")
    wall = _series(runs, job["run_id"], f"{CURVE}{RL_WALL}").rename(columns={"value": "wall_s"})
    joined = values.merge(wall, on="step")
    return pd.DataFrame({"step": (supervised_s + joined["wall_s"]) / 3600.0, "value": joined["value"]})


def _band(ax: Axes, series: list[pd.DataFrame], label: str, **style) -> None:
    """The mean over seeds with the seeds' min-max as a band; each seed is interpolated onto
    the union of the seeds' steps within its own range, so a mean never mixes seeds logged at
    different steps with seeds that were not logged there."""
    steps = np.unique(np.concatenate([s["step"].to_numpy() for s in series]))
    grid = np.full((len(series), len(steps)), np.nan)
    for i, s in enumerate(series):
        inside = (steps >= s["step"].min()) & (steps <= s["step"].max())
        grid[i, inside] = np.interp(steps[inside], s["step"], s["value"])
    (line,) = ax.plot(steps, np.nanmean(grid, axis=0), label=f"{label} (n={len(series)})", **style)
    ax.fill_between(steps, np.nanmin(grid, axis=0), np.nanmax(grid, axis=0), color=line.get_color(), alpha=0.2)


def _finish(ax: Axes, title: str, ylabel: str, xlabel: str = "actor steps") -> None:
    ax.set(title=title, xlabel=xlabel, ylabel=ylabel)
    if ax.lines:
        ax.legend(fontsize=7)
    else:
        ax.text(0.5, 0.5, "no runs", ha="center", va="center", transform=ax.transAxes)


def _having(jobs: pd.DataFrame, metric: str) -> pd.DataFrame:
    return jobs[jobs[metric].notna()] if metric in jobs else jobs.iloc[:0]


def figure7(runs: Runs) -> Figure:
    """Inters., TL and Ped. of every snapshot's bag against actor steps, per encoder (the
    paper's Figure 7 has the Inters. row), a row per metric and a column per scale; and
    Inters. against the hours of training, the supervised phase included, as the paper
    compares them (its RL-only encoders took 50% and 200% longer "even considering the time
    used for the supervised phase")."""
    shown = scales(runs)
    rows = [(metric, label, False) for metric, label in CURVES] + [(CURVES[0][0], CURVES[0][1], True)]
    fig = Figure(figsize=(max(5.5 * len(shown), 9.0), 3.4 * len(rows)), layout="constrained")
    encoders = FROZEN + RL_ONLY + CONTROLS
    jobs = _having(
        select(runs.jobs, {**DEFAULTS, "encoder": lambda j: j["encoder"].isin(encoders)}), "curve_inters_pct"
    )
    axes = fig.subplots(len(rows), len(shown), squeeze=False)
    for i, (metric, label, over_wall_time) in enumerate(rows):
        for j, scale in enumerate(shown):
            for encoder in encoders:
                chosen = _latest_per_seed(jobs[(jobs["scale"] == scale) & (jobs["encoder"] == encoder)])
                if over_wall_time:
                    series = [_over_wall_time(runs, job, metric) for _, job in chosen.iterrows()]
                else:
                    series = [_series(runs, r, f"{CURVE}{metric}") for r in chosen["run_id"]]
                series = [s for s in series if len(s)]
                if series:
                    style = "--" if encoder in RL_ONLY else ":" if encoder in CONTROLS else "-"
                    _band(axes[i, j], series, encoder, linestyle=style, marker=".")
            _finish(axes[i, j], f"scale={scale}", label, HOURS if over_wall_time else "actor steps")
    fig.suptitle(
        "Figure 7: the protocol over training\n"
        "(mean, min-max band over seeds; dashed: RL from pixels; dotted: controls)"
    )
    return fig


def _binned(series: pd.DataFrame, length: float) -> pd.DataFrame:
    width = max(length, 1.0) / BINS
    centre = (np.minimum(series["step"] // width, BINS - 1) + 0.5) * width
    return series.groupby(centre)["value"].mean().rename_axis("step").reset_index()


def training_curves(runs: Runs) -> Figure:
    """Episode return and loss per variant (the axes that vary among the runs), one column per scale."""
    shown = scales(runs)
    fig = Figure(figsize=(max(5.5 * len(shown), 9.0), 7), layout="constrained")
    axes = fig.subplots(len(TRAINING), len(shown), squeeze=False)
    for j, scale in enumerate(shown):
        for i, metric in enumerate(TRAINING):
            jobs = _having(runs.jobs[runs.jobs["scale"] == scale], metric)
            varying = [a for a in VARIANT_AXES if jobs[a].nunique(dropna=False) > 1] or ["encoder"]
            series = {run_id: _series(runs, run_id, metric) for run_id in jobs["run_id"]}
            length = max((s["step"].max() for s in series.values() if len(s)), default=1.0)
            for values, variant in jobs.groupby(varying, dropna=False):
                label = " ".join(f"{a}={v}" for a, v in zip(varying, values, strict=True))
                _band(axes[i, j], [_binned(series[r], length) for r in _latest_per_seed(variant)["run_id"]], label)
            _finish(axes[i, j], f"{metric}, scale={scale}", metric)
    fig.suptitle(f"Training curves (mean over {BINS} bins of the run; min-max band over seeds)")
    return fig


def samples(runs: Runs) -> Figure | None:
    """The supervised phase's sample grid (RGB | true | predicted labels) of the latest run that
    logged one, preferring the ``all`` encoder; None when no run has one."""
    jobs = _having(runs.jobs, "val_miou")
    order = jobs.iloc[
        np.lexsort((-jobs["start_time"].astype("int64").to_numpy(), (jobs["encoder"] != "all").to_numpy()))
    ]
    with tempfile.TemporaryDirectory(prefix="ia_bench_report_") as tmp:
        for _, run in order.iterrows():
            path = runs.artifact(run["run_id"], SAMPLE_GRID, Path(tmp))
            if path is not None:
                image = matplotlib.image.imread(path)
                height, width = image.shape[:2]
                fig = Figure(figsize=(8.27, min(11.69, 8.27 * height / width + 0.8)), layout="constrained")
                ax = fig.subplots()
                ax.imshow(image)
                ax.set_axis_off()
                ax.set_title(
                    f"Supervised phase samples: RGB | true labels | predicted labels\n"
                    f"encoder={run['encoder']}, scale={run['scale']}, seed={run['seed']}, run {run['run_id'][:8]}"
                )
                fig.legend(handles=_label_legend(), loc="outside lower center", ncols=3, frameon=False)
                return fig
    return None


def _label_legend() -> list[Patch]:
    """The label colours of the sample grid, one patch per semantic class."""
    return [
        Patch(facecolor=np.array(LABEL_RGB[c]) / 255, edgecolor="black", label=c.name.lower().replace("_", " "))
        for c in SemanticClass
    ]


def figures(runs: Runs) -> list[tuple[str, Figure]]:
    """Every figure the runs allow, by file name (the sample grid only when a run logged one)."""
    shown = [("figure7", figure7(runs)), ("training_curves", training_curves(runs)), ("samples_grid", samples(runs))]
    return [(name, fig) for name, fig in shown if fig is not None]


def save(fig: Figure, folder: Path, name: str) -> list[Path]:
    paths = [folder / f"{name}.png", folder / f"{name}.pdf"]
    for path in paths:
        fig.savefig(path, dpi=150)
    return paths
