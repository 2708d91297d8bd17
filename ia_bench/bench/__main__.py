"""``python -m ia_bench.bench {sim,render,rl,eval} [options]`` (``--help`` on each)."""

from __future__ import annotations

import argparse

from ia_bench.bench import eval as evaluation
from ia_bench.bench import render, rl, sim


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m ia_bench.bench", description=__doc__)
    sub = parser.add_subparsers(dest="bench", required=True)
    benches = {"sim": sim, "render": render, "rl": rl, "eval": evaluation}
    for name, module in benches.items():
        module.add_arguments(sub.add_parser(name, help=module.__doc__.splitlines()[0]))
    args = parser.parse_args(argv)
    benches[args.bench].run(args)


if __name__ == "__main__":
    main()
