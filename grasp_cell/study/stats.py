"""Summary statistics of the replay-tail study, on per-attempt 0/1 grasp successes."""

from __future__ import annotations

import numpy as np

from grasp_cell.intervals import is_defined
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
    return f"{100 * value:.1f}" if is_defined(value) else "–"


# --- study v2: probe metrics (the intervals are grasp_cell.intervals) ------------------------------------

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
