"""``python -m ia_bench.bench {sim,render,rl,eval,smoke} [options]`` (``--help`` on each)."""

from __future__ import annotations

import argparse

from ia_bench.bench import eval as evaluation
from ia_bench.bench import render, rl, sim, smoke

BENCHES = {"sim": sim, "render": render, "rl": rl, "eval": evaluation, "smoke": smoke}


def parser() -> argparse.ArgumentParser:
    bench = argparse.ArgumentParser(prog="python -m ia_bench.bench", description=__doc__)
    sub = bench.add_subparsers(dest="bench", required=True)
    for name, module in BENCHES.items():
        module.add_arguments(sub.add_parser(name, help=module.__doc__.splitlines()[0]))
    return bench


def main(argv: list[str] | None = None) -> None:
    args = parser().parse_args(argv)
    BENCHES[args.bench].run(args)


if __name__ == "__main__":
    main()
