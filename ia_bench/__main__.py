"""``python -m ia_bench``: the Hydra app (see ``ia_bench.pipeline.app``)."""

from ia_bench.pipeline.app import main

if __name__ == "__main__":
    main()
