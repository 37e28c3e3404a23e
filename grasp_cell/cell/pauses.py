"""Pauses in a fleet's outcome stream, measured on the monotonic clock, and steps of the wall clock.

A pause read off wall-clock timestamps (attempts.csv's `wall_time`, log lines) cannot be told from a step of the
host's clock: the runner therefore notes when each outcome arrived on the monotonic clock, and with every
resource sample how far the wall clock stands from it, so a soak reports both the longest silence of its cells
and every step of the wall clock.
"""

from __future__ import annotations

from collections.abc import Sequence

CLOCK_STEP_S = 1.0  # a change of wall minus monotonic time between two samples beyond this is a step


def _longest(arrivals: Sequence[float], grasps_before: Sequence[int], start: float) -> dict | None:
    if len(arrivals) < 2:
        return None
    gap, k = max((arrivals[i + 1] - arrivals[i], i) for i in range(len(arrivals) - 1))
    return {"gap_s": round(gap, 2), "after_s": round(arrivals[k] - start, 1), "at_attempts": grasps_before[k + 1]}


def longest_silences(arrivals: Sequence[float], cells: Sequence[str], is_grasp: Sequence[bool], start: float) -> dict:
    """The longest time without an outcome from any cell (the whole fleet standing still), and each cell's own;
    with when it began (s after `start`) and the fleet's executed grasps by then."""
    grasps_before, count = [], 0
    for grasp in is_grasp:
        grasps_before.append(count)
        count += bool(grasp)
    per_cell = {}
    for label in dict.fromkeys(cells):
        index = [i for i, cell in enumerate(cells) if cell == label]
        per_cell[label] = _longest([arrivals[i] for i in index], [grasps_before[i] for i in index], start)
    return {"fleet": _longest(arrivals, grasps_before, start), "per_cell": per_cell}


def clock_offset(wall: float, monotonic: float) -> float:
    return round(wall - monotonic, 3)


def clock_steps(samples: Sequence[dict], threshold_s: float = CLOCK_STEP_S) -> list[dict]:
    """Where the wall clock moved against the monotonic clock between two samples (`clock_offset_s`)."""
    steps = []
    for before, after in zip(samples, samples[1:]):
        if "clock_offset_s" in before and "clock_offset_s" in after:
            step = after["clock_offset_s"] - before["clock_offset_s"]
            if abs(step) > threshold_s:
                steps.append({"wall_s": after["wall_s"], "attempts": after["attempts"], "step_s": round(step, 3)})
    return steps
