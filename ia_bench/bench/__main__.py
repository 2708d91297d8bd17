"""``python -m ia_bench.bench {sim} [options]`` (``--help`` on each)."""

from __future__ import annotations

import argparse

from ia_bench.bench import sim


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m ia_bench.bench", description=__doc__)
    sub = parser.add_subparsers(dest="bench", required=True)
    sim.add_arguments(sub.add_parser("sim", help=sim.__doc__.splitlines()[0]))
    args = parser.parse_args(argv)
    {"sim": sim.run}[args.bench](args)


if __name__ == "__main__":
    main()
