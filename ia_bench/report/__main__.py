"""``python -m ia_bench.report``: the paper's tables and figures from the MLflow store, with the
published numbers beside them."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from ia_bench.pipeline.tracking import tracking_uri
from ia_bench.report import figures, pdf, render, runs
from ia_bench.report.tables import TABLES, Result, build, table_named


def parser() -> argparse.ArgumentParser:
    names = ", ".join(t.key for t in TABLES)
    p = argparse.ArgumentParser(
        prog="python -m ia_bench.report",
        description=__doc__,
        epilog="Output: <table>.csv (tidy, one row per cell), <table>.tex (booktabs), <table>.md, "
        "the figures as PNG and PDF, and report.pdf (metadata, one page per table and figure).",
    )
    p.add_argument(
        "--experiment",
        action="append",
        metavar="NAME",
        help="an MLflow experiment (a sweep's name, e.g. table1_encoders); repeatable; "
        "default: every experiment in the store",
    )
    p.add_argument(
        "--tables", metavar="LIST", help=f"comma-separated subset of: {names} (a number N means tableN); default: all"
    )
    p.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="output folder; default: reports/<experiment>/, or reports/all/ for several",
    )
    p.add_argument(
        "--tracking-uri",
        metavar="URI",
        help="default: $MLFLOW_TRACKING_URI if set, else sqlite:///<cwd>/mlflow.db (as the app)",
    )
    p.add_argument(
        "--archive",
        type=Path,
        metavar="DIR",
        help="a folder of runs kept as text (one run.json per run, e.g. reports/mini/runs): read beside the "
        "store, which may be absent, and where every run read from the store is archived first",
    )
    p.add_argument(
        "--log-to-mlflow",
        action="store_true",
        help="also log the report folder as artifacts of each experiment's latest sweep parent run",
    )
    return p


def summary(result: Result) -> str:
    """One line: how many cells have runs, and the baseline's first column against the paper."""
    cells = result.cells
    line = f"{result.table.key:>13}: {(cells['n'] > 0).sum()}/{len(cells)} cells filled"
    if result.table.baseline is not None:
        first = cells[(cells["row"] == result.table.baseline) & (cells["column"] == result.table.columns[0].key)]
        for _, cell in first.iterrows():
            ours = render.cell_text(cell, result.table.columns[0].digits)
            line += (
                f"; {cell['scale']}: {cell['label']} {cell['column_label']} {ours} (paper {render.paper_text(cell, 1)})"
            )
    return line


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    # one sample grid: no progress bar in the summary
    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    try:
        chosen = [table_named(n.strip()) for n in args.tables.split(",")] if args.tables else list(TABLES)
    except KeyError as err:
        print(
            f"ia_bench.report: unknown table {err} (choose from: {', '.join(t.key for t in TABLES)})", file=sys.stderr
        )
        return 2
    try:
        store = runs.load(tracking_uri(args.tracking_uri), args.experiment, args.archive)
    except runs.ReportError as err:
        print(f"ia_bench.report: {err}", file=sys.stderr)
        return 2
    name = store.experiments[0] if args.experiment and len(store.experiments) == 1 else "all"
    out = args.out or Path("reports") / name
    out.mkdir(parents=True, exist_ok=True)
    results = [build(table, store) for table in chosen]
    for result in results:
        render.write_csv(result, out)
        render.write_markdown(result, out / f"{result.table.key}.md")
        render.write_latex(result, out / f"{result.table.key}.tex")
    drawn = figures.figures(store)
    for fig_name, fig in drawn:
        figures.save(fig, out, fig_name)
    pages = pdf.write(out / "report.pdf", runs.metadata(store), results, [fig for _, fig in drawn])
    print(
        f"ia_bench.report: {len(store.jobs)} finished runs ({store.failed} failed) from {', '.join(store.experiments)}"
        f" -> {out.resolve()} (report.pdf: {pages} pages)"
    )
    for result in results:
        print(summary(result))
    if args.log_to_mlflow:
        logged = runs.log_report(store, out)
        print(f"logged to MLflow run(s) {', '.join(logged)}" if logged else "no sweep parent run to log the report to")
    return 0


if __name__ == "__main__":
    sys.exit(main())
