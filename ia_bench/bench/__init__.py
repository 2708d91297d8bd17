"""``python -m ia_bench.bench``: throughput benchmarks, each against a baseline measured in the same run."""
