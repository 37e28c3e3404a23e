"""Learning curves as PNG (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cell_contract.files import atomic_savefig
from cell_contract.run_tables import read_table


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
    rows = [row for row in read_table(attempts_csv) if row.get("primitive", "grasp") == "grasp"]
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


def plot_soak_resources(samples: list[dict], png: Path, full_at_attempts: int | None = None,
                        kills_at_attempts=(), title: str = "learner resources over a soak") -> Path:
    """The learner's RSS (MB) and open descriptors against attempts, the replay memory's fill and the cell
    kills marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    attempts = [s["attempts"] for s in samples]
    figure, (rss, fds) = plt.subplots(2, 1, figsize=(7, 5), dpi=110, sharex=True, height_ratios=(3, 1))
    rss.plot(attempts, [s["rss_mb"] for s in samples], lw=1, label="learner RSS")
    fds.plot(attempts, [s["fds"] for s in samples], lw=1, color="tab:green", label="open descriptors")
    for axes in (rss, fds):
        if full_at_attempts is not None:
            axes.axvline(full_at_attempts, color="grey", ls="--", lw=0.8)
        for k, at in enumerate(kills_at_attempts):
            axes.axvline(at, color="tab:red", lw=0.6, alpha=0.6, label="cell killed" if k == 0 and axes is rss else None)
        axes.grid(alpha=0.3)
    if full_at_attempts is not None:
        rss.text(full_at_attempts, rss.get_ylim()[0], " replay memory full", color="grey", va="bottom", fontsize=8)
    rss.set_ylabel("MB")
    fds.set_ylabel("descriptors")
    fds.set_xlabel("fleet grasp attempts")
    rss.set_title(title)
    rss.legend(loc="lower right", fontsize=8)
    figure.tight_layout()
    atomic_savefig(figure, png)
    plt.close(figure)
    return Path(png)
