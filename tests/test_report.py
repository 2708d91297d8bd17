"""The report against a real MLflow store of known synthetic runs (SQLite in a temp folder).

Every expected number below is computed here from the values the store was given, never read
from the report's own code.
"""

from __future__ import annotations

import contextlib
import math
import re
import sqlite3
import statistics
import subprocess
import sys
import time
from pathlib import Path

import matplotlib.image
import mlflow
import numpy as np
import pandas as pd
import pytest

from ia_bench.evaluation.benchmark import BENCHMARKS
from ia_bench.pipeline.tracking import experiment_id
from ia_bench.report.__main__ import main
from ia_bench.report.figures import HOURS, figure7, samples
from ia_bench.report.runs import ReportError, load, metadata
from ia_bench.report.stats import bootstrap_ci
from ia_bench.report.tables import TABLES, build, table_named
from ia_bench.vocab import SemanticClass

SWEEP_COMMAND = "python -m ia_bench -m --config-dir sweeps --config-name table1_encoders"
ALL_INTERS = {1: 61.9, 2: 58.0, 3: 70.0}  # encoder=all, Table 1's baseline
NOSEG_INTERS = {1: 58.0, 2: 40.0, 3: 75.0}
NOTL_INTERS = {1: 10.0, 2: 20.0, 3: 30.0, 4: 100.0}  # an outlier seed: IQM 25 != mean 40
ORACLE_TL = {1: 99.6, 2: 99.7}  # encoder=explicit at the mini scale, the oracle gate's
STEPS = 1000
# Table 4's jobs: an agent trained in town01, on the CARLA benchmark in a town under a weather set
BENCHMARK_RUNS = (
    ("corl2017_town01", "train", 88.0),
    ("corl2017_town02", "train", 64.0),
    ("corl2017_town01", "test", 52.0),
    ("nocrash_town02", "train", 40.0),
)
CURVES = {
    1: {0: 5.0, 300: 10.0, 500: 20.0, 700: 30.0, 1000: 40.0},  # half: the point at 500; all: at 1000
    2: {0: 1.0, 400: 15.0, 600: 25.0, 900: 35.0},
}  # half: the last point before 500 (400); all: 900


def _tags(encoder="all", seed=1, scale="smoke", reward="full", actions="steer27", **extra):
    tags = {
        "encoder": encoder,
        "reward": reward,
        "actions": actions,
        "town": "town05",
        "traffic": "default",
        "camera": "default",
        "apex": "inline",
        "scale": scale,
        "seed": str(seed),
        "git_commit": "abc123",
        "train_towns": "town05",
        "eval_suite": "town05",
        "ia_bench.run": "job",
        "encoder_key": f"key-{encoder}-{scale}",  # one encoder per variant and scale, whatever the RL seed
        **extra,
    }
    return {k: v for k, v in tags.items() if v is not None}


def _job(experiment, parent, tags, metrics, series=None, status="FINISHED", samples=None):
    run = mlflow.start_run(experiment_id=experiment, tags={**tags, "mlflow.parentRunId": parent})
    mlflow.log_params({"rl.steps": STEPS, "seed": tags["seed"]})
    mlflow.log_metrics(metrics)
    for key, points in (series or {}).items():
        for step, value in points.items():
            mlflow.log_metric(key, value, step=step)
    if samples is not None:
        mlflow.log_artifact(str(samples))
    if status == "FAILED":
        mlflow.set_tag("error", "config error: traffic.vehicles: must be >= 0")
    mlflow.end_run(status=status)
    return run.info.run_id


def _urban(policy, inters, tl=97.0, ped=80.0):
    return {f"{policy}_inters_pct": inters, f"{policy}_tl_pct": tl, f"{policy}_ped_pct": ped}


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """A sweep parent with its jobs (Tables 1, 2, stability, figures), a failed job, a rerun,
    an older run without train_towns/eval_suite, a mini-scale run and Table 3's runs."""
    root = tmp_path_factory.mktemp("store")
    uri = f"sqlite:///{root / 'mlflow.db'}"
    mlflow.set_tracking_uri(uri)
    table1 = experiment_id("table1_encoders", uri)
    with mlflow.start_run(
        experiment_id=table1,
        tags={"ia_bench.run": "sweep", "sweep_name": "table1_encoders", "sweep_command": SWEEP_COMMAND},
    ) as parent:
        pass
    pid = parent.info.run_id
    grid = root / "samples.png"
    matplotlib.image.imsave(grid, np.linspace(0, 1, 48).reshape(6, 8))
    _job(table1, pid, _tags("all", 1), _urban("agent", 0.0))  # an earlier run of the same job: the rerun replaces it
    time.sleep(0.01)
    osc = {
        1: {"highway_agent_osc_deg": 0.9, "agent_osc_deg": 5.0},
        2: {"agent_osc_deg": 1.2},
        3: {"highway_agent_osc_deg": 0.6},
    }
    for seed, inters in ALL_INTERS.items():
        series = (
            {
                "curve_inters_pct": CURVES[seed],
                "curve_tl_pct": {s: 100.0 - v for s, v in CURVES.get(seed, {}).items()},
                "curve_ped_pct": {s: v / 2 for s, v in CURVES.get(seed, {}).items()},
                # seed 1's snapshots know their hours of RL (1000 steps in 1 h), seed 2's do not
                **({"curve_rl_wall_s": {s: 3.6 * s for s in CURVES[seed]}} if seed == 1 else {}),
                "episode_return": {100: 1.0, 600: 2.0},
                "loss": {100: 0.5, 600: 0.2},
            }
            if seed in CURVES
            else None
        )
        _job(
            table1,
            pid,
            _tags("all", seed),
            {
                **_urban("agent", inters),
                **_urban("autopilot", 100.0 - seed),
                **_urban("random", float(seed)),
                **osc[seed],
                "val_miou": 0.5 + seed / 100,
                "pretrain_wall_s": 1800.0,  # the encoder's training, half an hour
                "train_wall_s": 1000.0 * seed,
            },
            series,
            samples=grid if seed == 1 else None,
        )
    for seed, inters in NOSEG_INTERS.items():  # older runs: no train_towns / eval_suite tags (their town's)
        _job(table1, pid, _tags("noseg", seed, train_towns=None, eval_suite=None), _urban("agent", inters))
    for seed, inters in NOTL_INTERS.items():
        _job(table1, pid, _tags("notl", seed), _urban("agent", inters))
    _job(table1, pid, _tags("random", 1), {}, status="FAILED")
    _job(table1, pid, _tags("all", 4, reward="no_angle"), _urban("agent", 99.0))  # Table 2's, never Table 1's
    _job(table1, pid, _tags("all", 1, scale="mini"), _urban("agent", 80.0))
    table3 = experiment_id("table3_generalisation", uri)
    _job(
        table3, None, _tags("all", 1, train_towns="town02,town04,town05", eval_suite="unseen_eu"), _urban("agent", 44.0)
    )
    # trained on its town
    _job(table3, None, _tags("all", 1, eval_suite="unseen_us", train_towns=None), _urban("agent", 33.0))
    oracle = experiment_id("oracle_gate", uri)
    for seed, tl in ORACLE_TL.items():
        references = {**_urban("autopilot", 100.0, 100.0, 100.0), **_urban("random", 0.1 * seed, 30.0, 70.0)}
        _job(oracle, None, _tags("explicit", seed, scale="mini"), {**_urban("agent", 100.0, tl, 93.0), **references})
    table4 = experiment_id("table4_carla_benchmark", uri)
    for suite, weathers, success in BENCHMARK_RUNS:
        benchmark = suite.split("_")[0]
        metrics = {
            f"{policy}_{benchmark}_{task}_success_pct": value
            for task in BENCHMARKS[benchmark]
            for policy, value in (("agent", success), ("autopilot", 100.0), ("random", 0.0))
        }
        tags = _tags("all", 1, scale="mini", town="town01", train_towns="town01", eval_suite=suite)
        _job(table4, None, {**tags, "eval_weathers": weathers}, metrics)
    return uri


@pytest.fixture(scope="module")
def report(store, tmp_path_factory):
    """The report of every experiment, and a second one of the two named experiments (logged back)."""
    first, second = tmp_path_factory.mktemp("first"), tmp_path_factory.mktemp("second")
    assert main(["--tracking-uri", store, "--out", str(first)]) == 0
    assert (
        main(
            [
                "--tracking-uri",
                store,
                "--out",
                str(second),
                "--experiment",
                "table1_encoders",
                "--experiment",
                "table3_generalisation",
                "--log-to-mlflow",
            ]
        )
        == 0
    )
    return first, second


def _cell(folder, table, row, column, scale="smoke"):
    cells = pd.read_csv(folder / f"{table}.csv", keep_default_na=False, na_values=[""])
    match = cells[(cells["row"] == row) & (cells["column"] == column) & (cells["scale"] == scale)]
    assert len(match) == 1
    return match.iloc[0]


def _seeds(values):
    return ";".join(f"{seed}:{value}" for seed, value in sorted(values.items()))


def test_cells_are_the_mean_and_sample_std_of_the_latest_run_per_seed(report):
    cell = _cell(report[0], "table1", "all", "inters")
    values = list(ALL_INTERS.values())
    assert cell["mean"] == pytest.approx(statistics.mean(values))
    assert cell["std"] == pytest.approx(statistics.stdev(values))  # ddof=1
    assert cell["std_ddof"] == 1
    assert cell["n"] == 3
    assert cell["seeds"] == "1:61.9;2:58.0;3:70.0"  # the rerun of seed 1 replaced its 0.0; no_angle's 99 is Table 2's
    assert cell["published"] == 61.9
    table2 = _cell(report[0], "table2", "no_angle", "inters")
    assert (table2["n"], table2["mean"]) == (1, 99.0)
    assert math.isnan(table2["std"])  # one seed: no sample std


def test_reference_rows_and_osc_read_the_baseline_runs(report):
    autopilot = _cell(report[0], "table1", "autopilot", "inters")
    assert autopilot["mean"] == pytest.approx(statistics.mean(100.0 - s for s in ALL_INTERS))
    random_policy = _cell(report[0], "table2", "random_policy", "inters")
    assert random_policy["seeds"] == _seeds({s: float(s) for s in ALL_INTERS})
    osc = _cell(report[0], "table2", "steer27", "osc")  # the highway loop's Osc. where a run has it
    assert osc["seeds"] == "1:0.9;2:1.2;3:0.6"


def test_a_table_beside_the_papers_numbers_at_another_scale_says_so(report):
    banner = "Scale smoke, mini: not the paper's"
    assert banner in (report[0] / "table1.md").read_text() and banner in (report[0] / "table1.tex").read_text()
    assert "not the paper's" not in (report[0] / "resources.md").read_text()  # no paper's numbers beside it


def test_resources_read_the_encoders_and_the_rl_phases_wall_time(report):
    assert _cell(report[0], "resources", "all", "rl_wall")["seeds"] == _seeds({s: 1000.0 * s for s in ALL_INTERS})
    assert _cell(report[0], "resources", "all", "pretrain_wall")["seeds"] == _seeds(dict.fromkeys(ALL_INTERS, 1800.0))


def test_probes_count_each_encoder_once_and_only_the_heads_it_has(report):
    miou = _cell(report[0], "probes", "all", "val_miou")
    assert (miou["n"], miou["seeds"]) == (1, "key-all-smoke:0.53")  # the latest of the 3 seeds' runs of one encoder
    assert not _cell(report[0], "probes", "noseg", "val_miou")["applies"]  # no decoder
    probes = (report[0] / "probes.md").read_text().splitlines()
    lines = {line.split(" | ")[1]: line for line in probes if line.startswith("| smoke |")}
    # noseg has no decoder (mIoU), notl no light-state head; all has both
    assert (lines["noseg"].count("n/a"), lines["notl"].count("n/a"), lines["all"].count("n/a")) == (2, 2, 0)


def test_the_oracle_table_reads_the_explicit_jobs_and_the_bounds_of_their_own_evaluations(report):
    oracle = _cell(report[0], "oracle", "explicit", "tl", scale="mini")
    assert (oracle["n"], oracle["seeds"]) == (2, _seeds(ORACLE_TL))
    random_policy = _cell(report[0], "oracle", "random_policy", "inters", scale="mini")
    assert random_policy["seeds"] == "1:0.1;2:0.2"  # not the mini all job's, which has no reference rows
    assert _cell(report[0], "table1", "random_policy", "inters", scale="mini")["n"] == 0
    assert _cell(report[0], "oracle", "predicted", "inters", scale="mini")["n"] == 0


def test_old_runs_without_towns_tags_count_as_evaluated_on_their_town(report):
    cell = _cell(report[0], "table1", "noseg", "inters")
    assert cell["seeds"] == _seeds(NOSEG_INTERS)


def test_scales_are_kept_apart(report):
    mini = _cell(report[0], "table1", "all", "inters", scale="mini")
    assert (mini["n"], mini["mean"], mini["seeds"]) == (1, 80.0, "1:80.0")
    assert math.isnan(mini["ci_low"]) and math.isnan(mini["std"])


def test_empty_cells_say_no_runs(report):
    cell = _cell(report[0], "table1", "random", "inters")  # its only run failed
    assert cell["n"] == 0 and math.isnan(cell["mean"])
    table1 = (report[0] / "table1.md").read_text()
    random_line = next(line for line in table1.splitlines() if line.startswith("| smoke | Random |"))
    assert random_line.count("no runs") == 3
    assert "no runs" in (report[0] / "table1.tex").read_text()
    probes = (report[0] / "probes.md").read_text()  # noseg's runs finished without a supervised phase
    noseg_line = next(line for line in probes.splitlines() if line.startswith("| smoke | noseg |"))
    assert f"no value ({len(NOSEG_INTERS)} runs)" in noseg_line


def test_bootstrap_interval_repeats_and_contains_the_mean(report):
    cells = [pd.read_csv(folder / "table1.csv") for folder in report]
    pd.testing.assert_frame_equal(cells[0], cells[1])
    cell = _cell(report[0], "table1", "all", "inters")
    assert cell["ci_low"] < cell["mean"] < cell["ci_high"]
    assert min(ALL_INTERS.values()) <= cell["ci_low"] and cell["ci_high"] <= max(ALL_INTERS.values())


def test_bootstrap_draws_from_its_own_seed():
    x = np.random.default_rng(7).normal(50.0, 10.0, size=12)  # continuous values: resamples rarely tie
    assert bootstrap_ci(x, seed=0) == bootstrap_ci(x, seed=0)
    assert bootstrap_ci(x, seed=0) != bootstrap_ci(x, seed=1)
    low, high = bootstrap_ci(x)
    assert low < x.mean() < high


def test_iqm_is_the_mean_of_the_middle_half(report):
    cell = _cell(report[0], "table1", "notl", "inters")
    assert cell["mean"] == pytest.approx(40.0)
    assert cell["iqm"] == pytest.approx((20.0 + 30.0) / 2)


def test_probability_of_improvement_over_seed_pairs(report):
    improvements = pd.read_csv(report[0] / "table1_improvement.csv")
    row = improvements[
        (improvements["scale"] == "smoke") & (improvements["versus"] == "noseg") & (improvements["column"] == "inters")
    ]
    # all = 61.9, 58.0, 70.0 against noseg = 58.0, 40.0, 75.0: wins 2, 1 + a tie, 2 of 9 pairs
    assert row["p_improvement"].item() == pytest.approx(5.5 / 9)
    against_no_runs = improvements[(improvements["scale"] == "smoke") & (improvements["versus"] == "random")]
    assert against_no_runs["p_improvement"].isna().all()


def test_stability_reads_the_curve_at_or_before_each_checkpoint(report):
    half = _cell(report[0], "stability", "all", "half")
    full = _cell(report[0], "stability", "all", "all")
    assert half["seeds"] == "1:20.0;2:15.0"
    assert full["seeds"] == "1:40.0;2:35.0"
    assert (half["published"], half["published_std"], half["published_n"]) == (24.9, 8.2, 6)


def test_figure7_draws_inters_tl_and_ped_of_every_snapshot_over_the_seeds(store):
    fig = figure7(load(store, ["table1_encoders"]))
    smoke = {(ax.get_ylabel(), ax.get_xlabel()): ax for ax in fig.axes if ax.get_title() == "scale=smoke"}
    assert [y for y, x in smoke if x == "actor steps"] == ["Inters. (%)", "TL (%)", "Ped. (%)"]
    for label, of in (("Inters. (%)", lambda v: v), ("TL (%)", lambda v: 100.0 - v), ("Ped. (%)", lambda v: v / 2)):
        (line,) = [line for line in smoke[label, "actor steps"].lines if line.get_label().startswith("all ")]
        assert line.get_label() == "all (n=2)"
        steps, values = line.get_data()
        assert (steps[0], steps[-1]) == (0, 1000)
        assert values[0] == pytest.approx((of(CURVES[1][0]) + of(CURVES[2][0])) / 2)  # both seeds at step 0
        assert values[-1] == pytest.approx(of(CURVES[1][1000]))  # seed 2 ends at 900: seed 1 alone


def _hours_axis(fig):
    (wall,) = [ax for ax in fig.axes if ax.get_title() == "scale=smoke" and ax.get_xlabel() == HOURS]
    assert wall.get_ylabel() == "Inters. (%)"
    return {line.get_label(): line.get_data() for line in wall.lines}


def test_figure7_draws_inters_over_the_hours_of_the_supervised_phase_and_rl_where_recorded(store):
    lines = _hours_axis(figure7(load(store, ["table1_encoders"])))
    hours, values = lines["all (n=1)"]  # seed 2's snapshots have no wall time: not drawn here
    assert hours.tolist() == pytest.approx([(1800.0 + 3.6 * s) / 3600 for s in CURVES[1]])  # its encoder's, then RL's
    assert values.tolist() == list(CURVES[1].values())


def test_figure7_over_hours_leaves_out_an_encoder_of_unknown_training_time_not_one_without_training(tmp_path):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    mlflow.set_tracking_uri(uri)
    figure = experiment_id("figure7_curves", uri)
    series = {"curve_inters_pct": {500: 1.0, 1000: 2.0}, "curve_rl_wall_s": {500: 900.0, 1000: 1800.0}}
    _job(figure, None, _tags("notl", 1), _urban("agent", 2.0), series)  # trained before its time was kept
    _job(figure, None, _tags("dqn", 1), _urban("agent", 2.0), series)  # RL alone: no supervised phase
    _job(figure, None, _tags("noseg", 1), {**_urban("agent", 2.0), "pretrain_wall_s": 3600.0}, series)
    lines = _hours_axis(figure7(load(uri, ["figure7_curves"])))
    assert sorted(lines) == ["dqn (n=1)", "noseg (n=1)"]
    assert lines["dqn (n=1)"][0].tolist() == [0.25, 0.5] and lines["noseg (n=1)"][0].tolist() == [1.25, 1.5]


def test_generalisation_rows_by_training_towns_and_eval_suite(report):
    assert _cell(report[0], "table3", "multi", "unseen_eu")["seeds"] == "1:44.0"
    assert _cell(report[0], "table3", "town05", "unseen_us")["seeds"] == "1:33.0"
    assert _cell(report[0], "table3", "town05", "unseen_eu")["n"] == 0


def _pdf_pages(path):
    return len(re.findall(rb"/Type\s*/Page(?![a-zA-Z])", path.read_bytes()))


def test_the_sample_grid_names_each_label_colour(store):
    grid = samples(load(store, None))
    assert [text.get_text() for text in grid.legends[0].get_texts()] == [
        c.name.lower().replace("_", " ") for c in SemanticClass
    ]


def test_table4_reads_each_task_in_the_train_and_the_test_town_under_its_weather_set(report):
    train = _cell(report[0], "table4", "corl2017_navigation_dynamic", "train_town", scale="mini")
    assert (train["seeds"], train["published"], train["published_lbc"]) == ("1:88.0", 100.0, 100.0)
    test = _cell(report[0], "table4", "corl2017_straight", "test_town", scale="mini")
    assert (test["seeds"], test["published_rl"]) == ("1:64.0", 74.0)
    assert _cell(report[0], "table4", "corl2017_one_turn_autopilot", "test_town", scale="mini")["seeds"] == "1:100.0"
    assert _cell(report[0], "table4", "nocrash_dense", "train_town", scale="mini")["n"] == 0  # only in town02
    dense = _cell(report[0], "table4", "nocrash_dense", "test_town", scale="mini")
    assert (dense["seeds"], dense["published"], dense["published_lbc"]) == ("1:40.0", 42.0, 51.0)
    assert math.isnan(dense["published_rl"])  # the paper quotes LBC alone on NoCrash
    twin = _cell(report[0], "table4_test_weathers", "corl2017_straight", "train_town", scale="mini")
    assert (twin["seeds"], twin["published_cal"]) == ("1:52.0", 100.0)
    assert _cell(report[0], "table4_test_weathers", "corl2017_straight", "test_town", scale="mini")["n"] == 0
    header = (report[0] / "table4.md").read_text()
    assert "Success % (test town) (LBC)" in header and "Success % (train town) (paper)" in header


def test_outputs_and_report_pages(report):
    folder = report[0]
    figures = ["figure7", "training_curves", "samples_grid"]  # the sample grid: one run logged samples.png
    for name in figures:
        assert (folder / f"{name}.png").stat().st_size > 0 and (folder / f"{name}.pdf").stat().st_size > 0
    tables = sorted(p.stem for p in folder.glob("*.md"))
    assert tables == sorted(t.key for t in TABLES)
    for table in tables:
        assert {r"\toprule", r"\midrule", r"\bottomrule"} <= set((folder / f"{table}.tex").read_text().split())
        assert "scale" in pd.read_csv(folder / f"{table}.csv").columns
    assert _pdf_pages(folder / "report.pdf") == 1 + len(tables) + len(figures)


def test_table_subset_default_folder_and_metadata(store, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["--tracking-uri", store, "--experiment", "table1_encoders", "--tables", "1,stability"]) == 0
    folder = tmp_path / "reports" / "table1_encoders"
    assert sorted(p.name for p in folder.glob("*.csv")) == [
        "stability.csv",
        "stability_improvement.csv",
        "table1.csv",
        "table1_improvement.csv",
    ]
    assert _pdf_pages(folder / "report.pdf") == 1 + 2 + 3
    out = capsys.readouterr().out
    assert str(folder) in out and "table1" in out and "stability" in out


def test_metadata_counts_runs_and_quotes_the_sweep(store):
    described = metadata(load(store, ["table1_encoders"]))
    finished = 1 + len(ALL_INTERS) + len(NOSEG_INTERS) + len(NOTL_INTERS) + 2  # the rerun, no_angle and mini
    assert described["runs"].startswith(f"{finished} finished, 1 failed")
    assert described["sweep command(s)"] == SWEEP_COMMAND
    assert described["git commit(s)"] == "abc123" and described["scale(s)"] == "mini, smoke"
    everything = metadata(load(store, None))["experiments"]  # MLflow's Default holds no run: not listed
    assert everything == "oracle_gate, table1_encoders, table3_generalisation, table4_carla_benchmark"


def test_report_logged_to_the_sweep_parent_run(store, report):
    client = mlflow.MlflowClient(store)
    parent = client.search_runs(
        [mlflow.get_experiment_by_name("table1_encoders").experiment_id], filter_string="tags.`ia_bench.run` = 'sweep'"
    )[0]
    assert "report/report.pdf" in {a.path for a in client.list_artifacts(parent.info.run_id, "report")}
    assert parent.data.tags["sweep_command"] == SWEEP_COMMAND


def test_unknown_experiment_or_table_is_one_line_and_status_2(store, capsys):
    assert main(["--tracking-uri", store, "--experiment", "nope"]) == 2
    err = capsys.readouterr().err
    assert "no experiment named 'nope'" in err and "table1_encoders" in err and err.count("\n") == 1
    assert main(["--tracking-uri", store, "--tables", "1,table9"]) == 2
    err = capsys.readouterr().err
    assert "unknown table 'table9'" in err and err.count("\n") == 1


def test_the_store_is_read_only_and_what_is_not_a_store_is_refused_untouched(store, tmp_path, capsys):
    empty, foreign = tmp_path / "empty.db", tmp_path / "foreign.db"
    empty.touch()
    with contextlib.closing(sqlite3.connect(foreign)) as db:
        db.execute("CREATE TABLE notes (text TEXT)")
    for path, why in (
        (empty, "no alembic_version, experiments, runs tables"),
        (foreign, "no alembic_version, experiments, runs tables"),
        (tmp_path / "absent.db", "no MLflow store at"),
    ):
        before = path.read_bytes() if path.exists() else None
        assert main(["--tracking-uri", f"sqlite:///{path}", "--out", str(tmp_path / "out")]) == 2
        assert why in capsys.readouterr().err
        assert (path.read_bytes() if path.exists() else None) == before  # not migrated into a store
    database = Path(store.removeprefix("sqlite:///"))
    before = database.read_bytes()
    assert main(["--tracking-uri", store, "--out", str(tmp_path / "report")]) == 0
    load(store, ["table1_encoders"]).store.client.create_experiment("written")  # even a write goes to the report's copy
    assert database.read_bytes() == before and "written" not in load(store, None).experiments
    assert not list(Path.cwd().glob("file:*"))  # no stray folders of a read-only URI taken for a path


def test_help_from_the_command_line():
    done = subprocess.run(
        [sys.executable, "-m", "ia_bench.report", "--help"], check=False, capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0
    for option in ("--experiment", "--tables", "--out", "--tracking-uri", "--archive", "--log-to-mlflow"):
        assert option in done.stdout


def _store_runs(uri, experiment=None):
    client = mlflow.MlflowClient(uri)
    return client.search_runs([e.experiment_id for e in client.search_experiments() if experiment in (None, e.name)])


def test_an_archive_regenerates_every_table_and_the_sample_grid_without_its_store(store, report, tmp_path):
    archive, from_archive = tmp_path / "runs", tmp_path / "from_archive"
    load(store, None, archive)  # archives every run it reads
    held = _store_runs(store)
    assert sorted(p.parent.name for p in archive.glob("*/*/run.json")) == sorted(r.info.run_id for r in held)
    absent = tmp_path / "absent.db"
    assert main(["--tracking-uri", f"sqlite:///{absent}", "--archive", str(archive), "--out", str(from_archive)]) == 0
    assert not absent.exists()
    tables = sorted(p.name for p in report[0].glob("*.csv"))  # the report of the store itself
    assert tables and sorted(p.name for p in from_archive.glob("*.csv")) == tables
    for name in tables:
        assert (from_archive / name).read_text() == (report[0] / name).read_text(), name
    assert (from_archive / "samples_grid.png").stat().st_size > 0 and (from_archive / "figure7.png").stat().st_size > 0
    archived = load(f"sqlite:///{absent}", ["table1_encoders"], archive)
    assert metadata(archived)["runs"] == metadata(load(store, ["table1_encoders"]))["runs"]
    assert metadata(archived)["tracking URI"] == f"archive {archive}"
    with pytest.raises(KeyError, match="a series the archive does not keep"):  # the report reads only curves
        archived.history(archived.jobs["run_id"].iloc[0], "agent_inters_pct")


def test_a_later_store_adds_its_runs_to_the_archived_ones_and_the_stores_copy_of_a_run_counts(store, tmp_path):
    archive = tmp_path / "runs"

    def inters(uri, row):
        cells = build(table_named("table1"), load(uri, ["table1_encoders"], archive)).cells
        return cells[(cells["row"] == row) & (cells["column"] == "inters") & (cells["scale"] == "smoke")].iloc[0]

    load(store, ["table1_encoders"], archive)
    seed2 = next(
        p
        for p in archive.glob("table1_encoders/*/run.json")
        if '"encoder":"all"' in p.read_text() and '"seed":"2"' in p.read_text()
    )
    edited = seed2.read_text().replace(f'"agent_inters_pct":{ALL_INTERS[2]}', '"agent_inters_pct":0.0')
    assert edited != seed2.read_text()
    seed2.write_text(edited)  # the store still holds the run: its values count, and are archived again
    later = f"sqlite:///{tmp_path / 'later.db'}"  # a new machine's store: none of the archived runs
    mlflow.set_tracking_uri(later)
    try:
        table1 = experiment_id("table1_encoders", later)
        for seed, value in ((1, 3.0), (2, 5.0)):
            _job(table1, None, _tags("random", seed), _urban("agent", value))
        _job(experiment_id("team/table1", later), None, _tags("random", 3), _urban("agent", 7.0))
    finally:
        mlflow.set_tracking_uri(store)
    assert inters(store, "all")["seeds"] == _seeds(ALL_INTERS)
    assert f'"agent_inters_pct":{ALL_INTERS[2]}' in seed2.read_text()
    assert inters(later, "random")["seeds"] == _seeds({1: 3.0, 2: 5.0})
    assert inters(later, "all")["seeds"] == _seeds(ALL_INTERS)  # from the archive alone
    assert len(list(archive.glob("table1_encoders/*/run.json"))) == len(_store_runs(store, "table1_encoders")) + 2
    with pytest.raises(ReportError, match="'team/table1': a name that is not a plain folder name"):
        load(later, ["team/table1"], archive)
