"""Intervals for the reported metrics (protocols.md): bootstrap for means, Wilson for rates."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["bootstrap_mean_ci", "wilson_ci"]


def bootstrap_mean_ci(
    values, level: float = 0.95, resamples: int = 10_000, seed: int = 0
) -> list[float]:
    """Percentile bootstrap interval of the mean; seeded, so it is reproducible."""
    x = np.asarray(values, dtype=np.float64)
    if x.size == 0:
        raise ValueError("values: empty")
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, size=(resamples, x.size))].mean(axis=1)
    a = (1.0 - level) / 2.0
    lo, hi = np.quantile(means, [a, 1.0 - a])
    return [float(lo), float(hi)]


def wilson_ci(successes: int, n: int, level: float = 0.95) -> list[float]:
    """Wilson score interval of a rate, as fractions in [0, 1]."""
    if n <= 0:
        raise ValueError("n: expected > 0")
    if not 0 <= successes <= n:
        raise ValueError(f"successes: expected 0..{n}, got {successes}")
    from statistics import NormalDist

    z = NormalDist().inv_cdf(0.5 + level / 2.0)
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return [max(0.0, centre - half), min(1.0, centre + half)]
