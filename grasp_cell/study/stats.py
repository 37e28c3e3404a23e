"""Summary statistics of the replay-tail study, on per-attempt 0/1 grasp successes."""

from __future__ import annotations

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
