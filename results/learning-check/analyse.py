"""Learning unchanged by the speed work: 3 seeds x 1000 grasp attempts before and after, side by side.

    .venv/bin/python results/learning-check/analyse.py runs/learning-check

"Before" is today's code with the two speed changes that are not bit for bit switched off
(before_params.yaml: the whole scene rendered every frame, updates on whole Q maps); "after" is the
default. Writes summary.json and learning_check.png here. The criterion, fixed before the runs: the
after seeds' mean success lies within the before seeds' range (min..max), on all 1000 attempts and on
the last 500; the paired difference (same seed) and the t intervals are reported beside it.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np

from cell_contract.files import atomic_savefig, atomic_write_json
from grasp_cell.plots import read_grasp_successes, sliding_mean
from grasp_cell.intervals import mean_ci, paired_difference

HERE = Path(__file__).resolve().parent
SEEDS = (0, 1, 2)
VARIANTS = ("before", "after")
WINDOWS = {"all": (0, 1000), "last500": (500, 1000)}


def run_figures(run_dir: Path) -> tuple[dict, list[float]]:
    summary = json.loads((run_dir / "summary.json").read_text())
    successes = read_grasp_successes(run_dir / "attempts.csv")
    with open(run_dir / "attempts.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    update_ms = [float(r["update_ms"]) for r in rows if r["update_ms"] not in ("", "nan")]
    figures = {f"success_{name}": float(np.mean(successes[a:b])) for name, (a, b) in WINDOWS.items()}
    figures.update(attempts=len(successes), summary_success_rate=summary["success_rate"], pushes=summary["pushes"],
                   update_ms_median=float(np.median(update_ms)) if update_ms else None,
                   wall_s=summary["wall_s"], commit=summary.get("commit"))
    return figures, successes


def main(runs: Path) -> int:
    figures, curves = {}, {}
    for variant in VARIANTS:
        for seed in SEEDS:
            name = f"{variant}-tail-seed{seed}"
            figures[name], curves[name] = run_figures(runs / name)
    comparison = {}
    for metric in (f"success_{w}" for w in WINDOWS):
        per = {v: {s: figures[f"{v}-tail-seed{s}"][metric] for s in SEEDS} for v in VARIANTS}
        before = list(per["before"].values())
        after_mean = float(np.mean(list(per["after"].values())))
        comparison[metric] = {
            "before": mean_ci(before), "after": mean_ci(list(per["after"].values())),
            "before_range": [min(before), max(before)],
            "after_mean_within_before_range": min(before) <= after_mean <= max(before),
            "after_minus_before_paired": paired_difference(per["after"], per["before"]),
        }
    document = {"what": "learning unchanged by the speed work: grasp_cell run --attempts 1000 --replay tail, "
                        "blocks, 8 objects, seeds 0-2; before = static_backdrop false + windowed_update false",
                "criterion": "after seeds' mean success within the before seeds' range, all 1000 and last 500",
                "runs": figures, "comparison": comparison}
    atomic_write_json(HERE / "summary.json", document)
    plot(curves, HERE / "learning_check.png")
    for metric, c in comparison.items():
        print(f"{metric}: before {c['before']['mean']:.3f} (range {c['before_range'][0]:.3f}-{c['before_range'][1]:.3f}),"
              f" after {c['after']['mean']:.3f}, within: {c['after_mean_within_before_range']}; paired after - before "
              f"{c['after_minus_before_paired']['mean']:+.3f} {c['after_minus_before_paired']['ci95']}")
    return 0


def plot(curves: dict, png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(8, 4.5), dpi=110)
    colours = {0: "tab:blue", 1: "tab:orange", 2: "tab:green"}
    for name, successes in curves.items():
        variant, seed = name.split("-")[0], int(name.rsplit("seed", 1)[1])
        axes.plot(np.arange(1, len(successes) + 1), sliding_mean(successes, 100), color=colours[seed],
                  linestyle="--" if variant == "before" else "-", label=f"{variant}, seed {seed}")
    axes.set_xlabel("grasp attempt")
    axes.set_ylabel("grasp success, last 100")
    axes.set_ylim(0, 1.02)
    axes.grid(alpha=0.3)
    axes.set_title("before (dashed: whole-scene render, full-map updates) and after (solid)")
    axes.legend(loc="lower right", ncol=2, fontsize=8)
    figure.tight_layout()
    atomic_savefig(figure, png)
    plt.close(figure)


if __name__ == "__main__":
    raise SystemExit(main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("runs/learning-check")))
