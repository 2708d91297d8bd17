"""The test protocol: episodes on scenario suites and their metrics."""
