"""The paper's tables as data: which runs fill each cell, which metric it reads, and the aggregation.

One structure drives every table. A :class:`Table` has rows and columns; each row and column
may narrow the run selection (``select``), and a cell's runs are those matching
:data:`DEFAULTS`, then the row's, then the column's criteria, at one scale. So an ablation row
changes one axis and every other axis stays at the paper's default setting (the ``all``
encoder, the full reward, 27 absolute steering values, one training town evaluated on its own
suite, default traffic) - a Table 2 run with ``reward=no_angle`` never leaks into Table 1.
A cell keeps one value per seed (the latest finished run with that metric: a rerun replaces
the earlier one) and aggregates seeds with :mod:`ia_bench.report.stats`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ia_bench.affordance.model import EncoderVariant
from ia_bench.evaluation.benchmark import BENCHMARKS
from ia_bench.pipeline.tracking import PRETRAIN_WALL
from ia_bench.report.published import published
from ia_bench.report.runs import Runs
from ia_bench.report.stats import probability_of_improvement, summarize

Criterion = str | Callable[[pd.DataFrame], pd.Series]  # an axis's value, or a mask over the jobs


def single_town(jobs: pd.DataFrame) -> pd.Series:
    return ~jobs["train_towns"].astype(str).str.contains(",")


def multi_town(jobs: pd.DataFrame) -> pd.Series:
    return jobs["train_towns"].astype(str).str.contains(",")


def home_suite(jobs: pd.DataFrame) -> pd.Series:
    """Evaluated on the suite of the town the job ran in (the paper's Tables 1, 2 and supplementary)."""
    return jobs["eval_suite"] == jobs["town"]


DEFAULTS: dict[str, Criterion] = {
    "encoder": "all",
    "reward": "full",
    "actions": "steer27",
    "traffic": "default",
    "train_towns": single_town,
    "eval_suite": home_suite,
}


def select(jobs: pd.DataFrame, criteria: Mapping[str, Criterion]) -> pd.DataFrame:
    mask = pd.Series(True, index=jobs.index)
    for axis, criterion in criteria.items():
        mask &= criterion(jobs) if callable(criterion) else jobs[axis] == criterion
    return jobs[mask]


@dataclass(frozen=True)
class Column:
    """What a column reads: the first of ``metrics`` a run has (``{policy}`` is the row's
    policy, ``{task}`` its task); with ``at``, that series' last point at or before ``at`` x the
    run's ``rl.steps``."""

    key: str
    label: str
    metrics: tuple[str, ...]
    select: Mapping[str, Criterion] = field(default_factory=dict)
    at: float | None = None
    digits: int = 1
    higher_is_better: bool = True
    head: str | None = None  # the EncoderVariant head it measures (segmentation, light_state): n/a for rows without

    def applies(self, row: Row) -> bool:
        """Whether the row's encoder has the head the column measures (rows not of one encoder: yes)."""
        encoder = row.select.get("encoder")
        return self.head is None or not isinstance(encoder, str) or getattr(EncoderVariant.preset(encoder), self.head)

    def names(self, row: Row) -> list[str]:
        return [m.format(policy=row.policy, task=row.task) for m in self.metrics]


@dataclass(frozen=True)
class Row:
    key: str
    label: str
    select: Mapping[str, Criterion] = field(default_factory=dict)
    policy: str = "agent"  # agent | autopilot | random: whose evaluation metrics the row reads
    task: str = ""  # the CARLA benchmark's <benchmark>_<task> the row reads (Table 4)


@dataclass(frozen=True)
class Table:
    key: str
    title: str
    rows: tuple[Row, ...]
    columns: tuple[Column, ...]
    baseline: str | None = None  # the row compared to every other agent row (probability of improvement)
    # what a cell keeps one value of: the job's seed, or the encoder (its measures do not depend on the RL seed)
    unit: str = "seed"
    methods: tuple[str, ...] = ()  # other published methods shown beside ours (published.BASELINES)


@dataclass
class Result:
    """A built table: ``cells`` (tidy, one row per scale x row x column; ``n`` counts the seeds
    with a value, ``runs`` the finished runs the cell matched) and ``improvements``
    (P(baseline better than row), per scale and column)."""

    table: Table
    cells: pd.DataFrame
    improvements: pd.DataFrame


INTERS = Column("inters", "Inters.", ("{policy}_inters_pct",))
TL = Column("tl", "TL", ("{policy}_tl_pct",))
PED = Column("ped", "Ped.", ("{policy}_ped_pct",))
OSC = Column("osc", "Osc. (deg)", ("highway_{policy}_osc_deg", "{policy}_osc_deg"), digits=2, higher_is_better=False)


BENCHMARK_SUITE = r"^(?:corl2017|nocrash)_"  # the eval_suite of a job on the CARLA benchmark: <benchmark>_<town>


def _on_benchmark(jobs: pd.DataFrame) -> tuple[pd.Series, pd.Series]:
    """Whether each job ran the CARLA benchmark, and whether in the town it trained in."""
    suite = jobs["eval_suite"].astype(str)
    return suite.str.match(BENCHMARK_SUITE), suite.str.split("_", n=1).str[-1] == jobs["town"]


def benchmark_in_own_town(jobs: pd.DataFrame) -> pd.Series:
    """On the CARLA benchmark in the town the job trained in (Table 4's train town)."""
    on, own = _on_benchmark(jobs)
    return on & own


def benchmark_in_other_town(jobs: pd.DataFrame) -> pd.Series:
    """On the CARLA benchmark in another town than it trained in (Table 4's test town)."""
    on, own = _on_benchmark(jobs)
    return on & ~own


TASK_LABELS = {
    "corl2017": (
        "CoRL2017",
        {
            "straight": "Straight",
            "one_turn": "One turn",
            "navigation": "Navigation",
            "navigation_dynamic": "Nav. dynamic",
        },
    ),
    "nocrash": ("NoCrash", {"empty": "Empty", "regular": "Regular", "dense": "Dense"}),
}


def benchmark_table(key: str, title: str, weathers: str) -> Table:
    """Table 4 under one weather set: per task, the agent and the two reference policies'
    success, in the town it trained in and in the other, beside every method the paper quotes."""
    rows = []
    for benchmark, tasks in BENCHMARKS.items():
        name, labels = TASK_LABELS[benchmark]
        for task in tasks:
            label = f"{name} {labels[task]}"
            for policy, suffix in (("agent", ""), ("autopilot", " (autopilot)"), ("random", " (random policy)")):
                row_key = f"{benchmark}_{task}" + (f"_{policy}" if suffix else "")
                rows.append(Row(row_key, label + suffix, {"eval_weathers": weathers}, policy, f"{benchmark}_{task}"))
    metric = ("{policy}_{task}_success_pct",)
    columns = (
        Column("train_town", "Success % (train town)", metric, {"eval_suite": benchmark_in_own_town}, digits=0),
        Column("test_town", "Success % (test town)", metric, {"eval_suite": benchmark_in_other_town}, digits=0),
    )
    return Table(key, title, tuple(rows), columns, methods=("rl", "cal", "cilrs", "lbc"))


def encoder_rows(labels: Mapping[str, str]) -> tuple[Row, ...]:
    return tuple(Row(key, label, {"encoder": key}) for key, label in labels.items())


# The autopilot and the random policy, read from the evaluation of the runs at the default setting
# (the table's baseline row): the paper's bounds, measured on the same scenarios.
REFERENCES = (
    Row("autopilot", "Autopilot (reference)", policy="autopilot"),
    Row("random_policy", "Random policy (reference)", policy="random"),
)
SCALES = ("smoke", "mini", "paper")  # the order scales are shown in; others follow by name


TABLES: tuple[Table, ...] = (
    Table(
        "table1",
        "Table 1: encoder ablation (what the encoder is trained on)",
        encoder_rows({"random": "Random", "notl": "No TL state", "noseg": "No segmentation", "all": "All affordances"})
        + REFERENCES,
        (INTERS, TL, PED),
        baseline="all",
    ),
    Table(
        "table2",
        "Table 2: reward shaping and action sets",
        (
            Row("constant_speed", "Constant desired speed", {"reward": "constant_speed"}),
            Row("no_angle", "No angle reward", {"reward": "no_angle"}),
            Row("derivative27", "27 steering (derivative)", {"actions": "derivative27"}),
            Row("steer9", "9 steering (absolute)", {"actions": "steer9"}),
            Row("steer27", "27 steering (absolute)"),
            *REFERENCES,
        ),
        (INTERS, TL, PED, OSC),
        baseline="steer27",
    ),
    Table(
        "table3",
        "Table 3: generalisation to unseen towns (Inters.)",
        (
            Row("town05", "Only Town05", {"train_towns": "town05"}),
            Row("multi", "Multi town", {"train_towns": multi_town}),
        ),
        tuple(
            Column(suite, f"Inters. {suite}", INTERS.metrics, {"eval_suite": suite})
            for suite in ("unseen_eu", "unseen_us")
        ),
        baseline="multi",
    ),
    Table(
        "oracle",
        "The oracle gate (not a paper table): the RL design on the ground-truth affordances, and on the heads'",
        (
            Row("explicit", "Oracle: ground-truth affordances", {"encoder": "explicit"}),
            Row("predicted", "Control: the all encoder's heads", {"encoder": "predicted"}),
            # the bounds from the oracle's own evaluations (the protocol's seeds are the job's)
            Row("autopilot", "Autopilot (reference)", {"encoder": "explicit"}, policy="autopilot"),
            Row("random_policy", "Random policy (reference)", {"encoder": "explicit"}, policy="random"),
        ),
        (INTERS, TL, PED, OSC),
        baseline="explicit",
    ),
    Table(
        "stability",
        "Stability over seeds: Inters. at half and all of the run's rl.steps (paper: 10M and 20M)",
        encoder_rows({"notl": "No TL state", "noseg": "No segmentation", "all": "All affordances"}),
        (
            Column("half", "Inters. @ 1/2 steps", ("curve_inters_pct",), at=0.5),
            Column("all", "Inters. @ all steps", ("curve_inters_pct",), at=1.0),
        ),
        baseline="all",
    ),
    Table(
        "supplementary",
        "Supplementary: temporal variants of the encoder",
        encoder_rows(
            {
                "one_in_one_out": "One input one output",
                "four_in_one_out": "4 input one output",
                "unet_skip": "U-net skip connection",
                "all": "All affordances",
            }
        )
        + REFERENCES,
        (INTERS, TL, PED),
        baseline="all",
    ),
    Table(
        "probes",
        "Supervised phase: linear probes of the frozen features, segmentation and light state (one value per encoder)",
        encoder_rows(
            {e: e for e in ("random", "notl", "noseg", "all", "one_in_one_out", "four_in_one_out", "unet_skip")}
        ),
        tuple(
            Column(m, m.replace("_", " "), (m,), digits=3, head=head)
            for m, head in (
                ("probe_light_state", None),
                ("probe_obstacle_ahead", None),
                ("probe_obstacle_in_view", None),
                ("test_probe_light_state", None),
                ("test_probe_obstacle_ahead", None),
                ("test_probe_obstacle_in_view", None),
                ("val_miou", "segmentation"),
                ("test_miou", "segmentation"),
                ("val_light_state_acc", "light_state"),
                ("test_light_state_acc", "light_state"),
            )
        ),
        unit="encoder_key",
    ),
    benchmark_table("table4", "Table 4: the CARLA benchmark's success rates, train weathers", "train"),
    benchmark_table(
        "table4_test_weathers", "Table 4, supplementary: the CARLA benchmark's success rates, test weathers", "test"
    ),
    Table(
        "resources",
        "Resources: replay memory per transition against a pixel stack, throughput, the encoder's and the RL"
        " phase's wall time",
        encoder_rows({e: e for e in ("all", "notl", "noseg", "random", "dqn84", "dqn", "resnet_scratch")}),
        (
            Column("replay_bytes", "replay B/transition", ("replay_bytes_per_transition",), digits=0),
            Column("pixel_bytes", "pixel stack B", ("replay_pixel_stack_bytes",), digits=0),
            Column("actor_rate", "actor steps/s", ("actor_steps_per_s",)),
            Column("learner_rate", "learner updates/s", ("learner_updates_per_s",), digits=2),
            Column("pretrain_wall", "encoder training (s)", (PRETRAIN_WALL,), digits=0, higher_is_better=False),
            Column("rl_wall", "RL wall time (s)", ("train_wall_s",), digits=0, higher_is_better=False),
        ),
    ),
)


def run_value(runs: Runs, run: pd.Series, column: Column, row: Row) -> float:
    """One run's value for a column (NaN when the run has none of its metrics)."""
    for name in column.names(row):
        if pd.isna(run.get(name)):
            continue
        if column.at is None:
            return float(run[name])
        if pd.isna(run["rl_steps"]):
            continue
        series = runs.history(run["run_id"], name)
        series = series[series["step"] <= column.at * run["rl_steps"]]
        if len(series):
            return float(series.sort_values(["step", "timestamp"])["value"].iloc[-1])
    return float("nan")


def cell(runs: Runs, row: Row, column: Column, scale: str, unit: str = "seed") -> tuple[dict, int]:
    """``{unit: value}`` of a cell (the latest finished run per seed, or per encoder, that has
    the column's metric), and how many finished runs the cell's criteria matched, with the
    metric or not."""
    jobs = select(runs.jobs[runs.jobs["scale"] == scale], {**DEFAULTS, **row.select, **column.select})
    values = [run_value(runs, run, column, row) for _, run in jobs.iterrows()]
    units = jobs[unit] if unit == "seed" else jobs[unit].fillna(jobs["run_id"])  # untagged runs: each its own
    found = pd.DataFrame({"unit": units, "start_time": jobs["start_time"], "value": values}).dropna()
    kept = found.sort_values("start_time").groupby("unit").tail(1)
    keys = kept["unit"].astype(int) if unit == "seed" else kept["unit"]
    return dict(zip(keys, kept["value"], strict=True)), len(jobs)


def scales(runs: Runs) -> list[str]:
    """The scales the report covers: every scale a finished job ran at (a table with no runs still renders)."""
    present = set(runs.jobs["scale"])
    return [s for s in SCALES if s in present] + sorted(present - set(SCALES)) or ["n/a"]


def build(table: Table, runs: Runs) -> Result:
    cells, per_seed = [], {}
    for scale in scales(runs):
        for row in table.rows:
            for column in table.columns:
                applies = column.applies(row)
                values, matched = cell(runs, row, column, scale, table.unit) if applies else ({}, 0)
                per_seed[scale, row.key, column.key] = values
                ref = published(table.key, row.key, column.key)
                cells.append(
                    {
                        "table": table.key,
                        "scale": scale,
                        "row": row.key,
                        "label": row.label,
                        "column": column.key,
                        "column_label": column.label,
                        "metric": "|".join(column.names(row)) + (f"@{column.at}xrl.steps" if column.at else ""),
                        **summarize(values),
                        "runs": matched,
                        "applies": applies,
                        "published": ref.mean,
                        "published_std": ref.std,
                        "published_n": ref.n,
                        **{f"published_{m}": published(table.key, row.key, column.key, m).mean for m in table.methods},
                    }
                )
    return Result(table, pd.DataFrame(cells), _improvements(table, per_seed, scales(runs)))


def _improvements(
    table: Table, per_seed: dict[tuple[str, str, str], dict[int, float]], shown: list[str]
) -> pd.DataFrame:
    """P(baseline better than row) for every other agent row, column and scale ("better": lower Osc.)."""
    if table.baseline is None:
        return pd.DataFrame()
    lines = []
    for scale in shown:
        for row in (r for r in table.rows if r.policy == "agent" and r.key != table.baseline):
            for column in table.columns:
                sign = 1.0 if column.higher_is_better else -1.0
                x = sign * np.array(list(per_seed[scale, table.baseline, column.key].values()))
                y = sign * np.array(list(per_seed[scale, row.key, column.key].values()))
                lines.append(
                    {
                        "table": table.key,
                        "scale": scale,
                        "column": column.key,
                        "row": table.baseline,
                        "versus": row.key,
                        "p_improvement": probability_of_improvement(x, y),
                        "n_row": len(x),
                        "n_versus": len(y),
                    }
                )
    return pd.DataFrame(lines)


def table_named(name: str) -> Table:
    """A table by key; a bare number is Table <number> (``1`` is ``table1``)."""
    key = f"table{name}" if name.isdigit() else name
    for table in TABLES:
        if table.key == key:
            return table
    raise KeyError(name)
