"""Learning curves as PNG (matplotlib, headless)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from cell_contract.files import atomic_savefig


def sliding_mean(values, window: int) -> np.ndarray:
    """Mean over the last `window` values at every index (shorter at the start)."""
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return values
    cumulative = np.concatenate([[0.0], np.cumsum(values)])
    index = np.arange(1, values.size + 1)
    start = np.maximum(0, index - window)
    return (cumulative[index] - cumulative[start]) / (index - start)


def read_grasp_successes(attempts_csv: Path) -> list[float]:
    """Success (0/1) of every grasp attempt, in order, from a policy attempts.csv."""
    with open(attempts_csv, newline="") as handle:
        rows = [row for row in csv.DictReader(handle) if row.get("primitive", "grasp") == "grasp"]
    return [1.0 if str(row["success"]).lower() in ("1", "true", "1.0") else 0.0 for row in rows]


def plot_learning_curve(successes, png: Path, window: int = 50, title: str = "grasp success") -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(7, 4), dpi=110)
    attempts = np.arange(1, len(successes) + 1)
    axes.plot(attempts, sliding_mean(successes, window), label=f"success, last {window} grasps")
    axes.set_xlabel("grasp attempt")
    axes.set_ylabel("success rate")
    axes.set_ylim(0, 1.02)
    axes.grid(alpha=0.3)
    axes.set_title(title)
    axes.legend(loc="lower right")
    figure.tight_layout()
    atomic_savefig(figure, png)
    plt.close(figure)
    return Path(png)
