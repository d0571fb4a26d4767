"""Statistics over seeds and tasks (percent success rates in, numbers out; no tables, no files)."""

from __future__ import annotations

import math

import numpy as np


def mean_std_ci(values) -> tuple[float, float, int, float, float]:
    """(mean, sample std, n, 95% CI low, high) of per-seed scores; std/CI are NaN when n < 2."""
    from scipy import stats

    v = np.asarray(values, dtype=float)
    n = len(v)
    if n == 0:
        return (math.nan,) * 2 + (0,) + (math.nan,) * 2
    mean = float(v.mean())
    if n < 2:
        return mean, math.nan, n, math.nan, math.nan
    std = float(v.std(ddof=1))
    half = float(stats.t.ppf(0.975, n - 1)) * std / math.sqrt(n)
    return mean, std, n, mean - half, mean + half
