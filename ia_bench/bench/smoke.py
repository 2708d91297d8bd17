"""The smoke pipeline's wall time, alone and with a second one started beside it.

Each run is ``python -m ia_bench`` (collect, pretrain, train, evaluate at the smoke scale) in a
folder of its own, its cache and SQLite store fresh as on a clean clone, so nothing is read
back. Under load the loop once collapsed rather than slowed (9 min 48 s beside a second job,
against ~1 min alone): ``beside`` is the wall time until both of two runs started at once are
done, against ``alone`` in the same invocation. Medians of ``--repeats``. The app's overrides
pass through (``python -m ia_bench.bench smoke seed=2``); a run's output is shown only when it
fails.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path

LOG = "app.log"  # each run's stdout and stderr, in its folder (a pipe left unread would block it)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("overrides", nargs="*", help="the app's overrides (seed=2 town=town02 ...)")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument(
        "--beside", action=argparse.BooleanOptionalAction, default=True, help="also time two runs started at once"
    )


def shown(overrides: list[str]) -> str:
    """The app's command line as a researcher would type it."""
    return " ".join(["python -m ia_bench", *overrides])


def wall_s(count: int, overrides: list[str]) -> float:
    """Seconds until ``count`` runs of the app, started at once, each in a fresh folder, are all done."""
    environment = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}  # each its own store
    command = [sys.executable, "-m", "ia_bench", *overrides]
    with ExitStack() as stack:
        folders = [Path(stack.enter_context(tempfile.TemporaryDirectory())) for _ in range(count)]
        start = time.perf_counter()
        runs = []
        try:
            for folder in folders:
                log = stack.enter_context((folder / LOG).open("w"))
                process = subprocess.Popen(command, cwd=folder, env=environment, stdout=log, stderr=subprocess.STDOUT)
                runs.append(process)
            codes = [process.wait() for process in runs]
        finally:  # interrupted (Ctrl-C): no run left behind in a folder about to be removed
            for process in runs:
                if process.poll() is None:
                    process.kill()
                    process.wait()
        seconds = time.perf_counter() - start
        for folder, code in zip(folders, codes):
            if code != 0:
                tail = (folder / LOG).read_text()[-3000:]
                raise SystemExit(f"{shown(overrides)} failed (exit {code}):\n{tail}")
    return seconds


def run(args: argparse.Namespace) -> None:
    alone = statistics.median(wall_s(1, args.overrides) for _ in range(args.repeats))
    print(f"smoke pipeline alone: {alone:.1f} s ({shown(args.overrides)}, fresh cache and store)")
    if args.beside:
        beside = statistics.median(wall_s(2, args.overrides) for _ in range(args.repeats))
        print(f"smoke pipeline beside a second: {beside:.1f} s (both done; x{beside / alone:.2f} alone)")
