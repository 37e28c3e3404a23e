"""Confidence intervals over seeds: Student-t quantiles (no SciPy in the pinned set), the mean with its t
interval, and the paired difference of two agents on the same seeds. Shared by the studies, the benchmarks
and the result scripts."""

from __future__ import annotations

import functools
import math

import numpy as np


def _t_density_constant(df: float) -> float:
    return math.exp(math.lgamma((df + 1) / 2) - math.lgamma(df / 2)) / math.sqrt(df * math.pi)


def student_t_cdf(x: float, df: float) -> float:
    """P(T <= x) for Student's t with `df` degrees of freedom (Simpson's rule on the density).

    Accurate to about 1e-9 for the |x| <= 70 a 95 % interval ever needs; no SciPy in the pinned set.
    """
    if df <= 0:
        raise ValueError(f"degrees of freedom must be > 0, got {df}")
    if x == 0:
        return 0.5
    steps = 4000  # even, for Simpson
    u = np.linspace(0.0, abs(x), steps + 1)
    density = _t_density_constant(df) * (1.0 + u * u / df) ** (-(df + 1) / 2)
    weights = np.ones(steps + 1)
    weights[1:-1:2], weights[2:-1:2] = 4.0, 2.0
    half = float(weights @ density) * (abs(x) / steps) / 3
    return 0.5 + half if x > 0 else 0.5 - half


@functools.lru_cache(maxsize=256)
def student_t_quantile(probability: float, df: float) -> float:
    """The x with P(T <= x) = probability (bisection on student_t_cdf)."""
    if not 0.0 < probability < 1.0:
        raise ValueError(f"probability must be in (0, 1), got {probability}")
    if probability == 0.5:
        return 0.0
    if probability < 0.5:
        return -student_t_quantile(1.0 - probability, df)
    low, high = 0.0, 1.0
    while student_t_cdf(high, df) < probability:
        high *= 2.0
    for _ in range(80):
        middle = (low + high) / 2
        if student_t_cdf(middle, df) < probability:
            low = middle
        else:
            high = middle
    return (low + high) / 2


def is_defined(value) -> bool:
    """A metric's value on a seed, not None (undefined there) or NaN."""
    return value is not None and not (isinstance(value, float) and math.isnan(value))


def mean_ci(values, level: float = 0.95) -> dict:
    """Mean over seeds with a seed-level Student-t interval: mean ± t(n-1) s / sqrt(n).

    t rather than a bootstrap: with 5 seeds a percentile bootstrap's interval is too narrow (it cannot
    reach past the sample's range and ignores the uncertainty of s), while t is exact for normal seed
    means and close for means of 1000 Bernoulli attempts. None and NaN values (a metric undefined on a
    seed) are left out, and `n` counts the values kept; fewer than 2 give no interval.
    """
    kept = [float(v) for v in values if is_defined(v)]
    n = len(kept)
    if n == 0:
        return {"mean": None, "ci95": None, "n": 0}
    mean = float(np.mean(kept))
    if n < 2:
        return {"mean": mean, "ci95": None, "n": 1}
    half = student_t_quantile(0.5 + level / 2, n - 1) * float(np.std(kept, ddof=1)) / math.sqrt(n)
    return {"mean": mean, "ci95": [mean - half, mean + half], "n": n}


def paired_difference(first: dict, second: dict, level: float = 0.95) -> dict:
    """first - second over the seeds both have (seed -> value): the paired mean and its t interval."""
    seeds = sorted(s for s in set(first) & set(second) if is_defined(first[s]) and is_defined(second[s]))
    result = mean_ci([first[s] - second[s] for s in seeds], level)
    result["seeds"] = seeds
    return result
