"""Statistics over seeds, following rliable (Agarwal et al., 2021) for the few-seed regime.

With 2-6 seeds a mean alone misleads, so every cell also carries the std (ddof=1, the sample
std: NaN for one seed), the per-seed values, a 95% percentile bootstrap interval of the mean
and the interquartile mean. rliable's stratified bootstrap resamples runs within each task; a
cell here is one task, so it resamples seeds. Each interval draws from its own
``numpy.random.default_rng(seed)``, so a cell's interval does not depend on which cells were
computed before it and a report repeats exactly.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from scipy.stats import trim_mean

DDOF = 1
RESAMPLES = 2000
LEVEL = 0.95


def bootstrap_ci(
    values: np.ndarray, seed: int = 0, resamples: int = RESAMPLES, level: float = LEVEL
) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean; NaN for fewer than 2 values (one seed has no spread to resample)."""
    x = np.asarray(values, dtype=float)
    if x.size < 2:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, size=(resamples, x.size))].mean(axis=1)
    low, high = np.percentile(means, [100 * (1 - level) / 2, 100 * (1 + level) / 2])
    return float(low), float(high)


def iqm(values: np.ndarray) -> float:
    """Interquartile mean: the mean of the middle 50% (rliable's aggregate, robust to one outlier seed)."""
    x = np.asarray(values, dtype=float)
    return float(trim_mean(x, 0.25)) if x.size else float("nan")


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) + 0.5 P(X = Y) over all pairs of a seed of X and a seed of Y (rliable's
    Mann-Whitney form); NaN when either side has no seeds."""
    x, y = np.asarray(x, dtype=float)[:, None], np.asarray(y, dtype=float)[None, :]
    if x.size == 0 or y.size == 0:
        return float("nan")
    return float(np.mean((x > y) + 0.5 * (x == y)))


def summarize(per_seed: Mapping[int, float], seed: int = 0) -> dict[str, float | int | str]:
    """A cell's statistics from its ``{seed: value}``: mean, std (ddof=1), n, the bootstrap
    interval, the IQM and the per-seed values as ``"1:61.9;2:58.0"`` (sorted by seed)."""
    seeds = sorted(per_seed)
    x = np.array([per_seed[s] for s in seeds], dtype=float)
    low, high = bootstrap_ci(x, seed)
    return {
        "mean": float(x.mean()) if x.size else float("nan"),
        "std": float(x.std(ddof=DDOF)) if x.size > DDOF else float("nan"),
        "std_ddof": DDOF,
        "n": int(x.size),
        "ci_low": low,
        "ci_high": high,
        "iqm": iqm(x),
        "seeds": ";".join(f"{s}:{round(float(v), 4)}" for s, v in zip(seeds, x, strict=True)),
    }
