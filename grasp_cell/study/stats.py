"""Summary statistics of the replay-tail study, on per-attempt 0/1 grasp successes."""

from __future__ import annotations

import functools
import math

import numpy as np

from grasp_cell.plots import sliding_mean


def _mean(values) -> float | None:
    values = list(values)
    return float(np.mean(values)) if values else None


def attempts_to_reach(successes, level: float = 0.8, window: int = 50) -> int | None:
    """First attempt (1-based) at which the last `window` grasps reach `level` success."""
    curve = sliding_mean(successes, window)
    for index in range(window - 1, len(curve)):
        if curve[index] >= level:
            return index + 1
    return None


def run_statistics(successes, novelty_after: int) -> dict:
    s = list(successes)
    after = s[novelty_after:] if novelty_after else []
    return {
        "attempts": len(s),
        "overall": _mean(s),
        "after_novelty": _mean(after),
        "first_200_after_novelty": _mean(after[:200]),
        "last_500": _mean(s[-500:]),
        "attempts_to_80": attempts_to_reach(s),
    }


def _spread(values) -> tuple[float | None, float | None]:
    values = [v for v in values if v is not None]
    if not values:
        return None, None
    std = float(np.std(values, ddof=1)) if len(values) > 1 else 0.0
    return float(np.mean(values)), std


def strategy_summary(per_seed: dict[int, dict]) -> dict:
    """Mean and spread over seeds of each run statistic (success ratios in 0..1)."""
    runs = [per_seed[seed] for seed in sorted(per_seed)]
    overall_mean, overall_std = _spread(r["overall"] for r in runs)
    after_mean, after_std = _spread(r["after_novelty"] for r in runs)
    first_mean, _ = _spread(r["first_200_after_novelty"] for r in runs)
    last_mean, _ = _spread(r["last_500"] for r in runs)
    reach = [r["attempts_to_80"] for r in runs]
    reached = [r for r in reach if r is not None]
    return {
        "overall_mean": overall_mean, "overall_std": overall_std,
        "after_novelty_mean": after_mean, "after_novelty_std": after_std,
        "first_200_after_novelty_mean": first_mean, "last_500_mean": last_mean,
        "attempts_to_80": float(np.mean(reached)) if reached and len(reached) == len(reach) else None,
        "seeds": sorted(per_seed), "per_seed": {str(k): per_seed[k] for k in sorted(per_seed)},
    }


def percent(value) -> str:
    return "–" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{100 * value:.1f}"


# --- study v2: seed-level confidence intervals, paired differences, probe metrics -------------------------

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


def mean_ci(values, level: float = 0.95) -> dict:
    """Mean over seeds with a seed-level Student-t interval: mean ± t(n-1) s / sqrt(n).

    t rather than a bootstrap: with 5 seeds a percentile bootstrap's interval is too narrow (it cannot
    reach past the sample's range and ignores the uncertainty of s), while t is exact for normal seed
    means and close for means of 1000 Bernoulli attempts. None values (a metric undefined on a seed)
    are left out and counted in `n`; fewer than 2 values give no interval.
    """
    kept = [float(v) for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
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
    seeds = sorted(s for s in set(first) & set(second) if first[s] is not None and second[s] is not None)
    result = mean_ci([first[s] - second[s] for s in seeds], level)
    result["seeds"] = seeds
    return result


def window_mean(successes, start: int, stop: int | None = None) -> float | None:
    """Mean of successes[start:stop] (0-based attempts); None when that window is empty."""
    return _mean(list(successes)[start:stop])


def forgetting(pre_probes: dict[int, float], shift_after: int, end: int) -> float | None:
    """Best pre-shift-task probe at or before the shift minus the pre-shift-task probe at the end."""
    before = [v for a, v in pre_probes.items() if a <= shift_after and v is not None]
    if not before or pre_probes.get(end) is None:
        return None
    return max(before) - pre_probes[end]


def recovery_attempts(post_probes: dict[int, float], shift_after: int, final_points=(), fraction: float = 0.9) -> int | None:
    """Training attempts after the shift until the post-shift-task probe first reaches `fraction` of its final value.

    The final value is the mean of the probes at `final_points` (default: the last probe point). The probe at the
    shift itself counts (0 attempts: nothing to recover). None when a needed probe is missing.
    """
    points = sorted(a for a in post_probes if a >= shift_after)
    final_points = list(final_points) or points[-1:]
    if not points or any(post_probes.get(a) is None for a in final_points):
        return None
    level = fraction * float(np.mean([post_probes[a] for a in final_points]))
    for attempt in points:
        if post_probes[attempt] is not None and post_probes[attempt] >= level - 1e-12:
            return attempt - shift_after
    return None  # unreachable when the final points are probe points: the last one reaches its own mean or another does


def curve_recovery_attempts(successes, shift_after: int, window: int = 50, final: int = 250,
                            fraction: float = 0.9) -> int | None:
    """The same on the training curve: attempts after the shift until the mean of the last `window`
    post-shift attempts reaches `fraction` of the mean of the run's last `final` attempts."""
    after = list(successes)[shift_after:]
    if len(after) < max(window, final):
        return None
    level = fraction * float(np.mean(after[-final:]))
    running = np.convolve(np.asarray(after, dtype=float), np.ones(window) / window, mode="valid")
    hits = np.nonzero(running >= level - 1e-12)[0]
    return int(hits[0]) + window if hits.size else None
