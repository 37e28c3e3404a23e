"""Learning unchanged by the speed work: 3 seeds x 1000 grasp attempts before and after, side by side.

    .venv/bin/python results/learning-check/analyse.py runs/learning-check

"Before" is today's code with the two speed changes that are not bit for bit switched off
(before_params.yaml: the whole scene rendered every frame, updates on whole Q maps); "after" is the
default. Writes summary.json and learning_check.png here. The criterion, fixed before the runs: the
after seeds' mean success lies within the before seeds' range (min..max), on all 1000 attempts and on
the last 500; the paired difference (same seed) and the t intervals are reported beside it.
"""

from __future__ import annotations

import sys
from pathlib import Path

from cell_contract.files import atomic_write_json
from grasp_cell.study.paired_runs import WINDOWS, compare, plot_curves, run_figures

HERE = Path(__file__).resolve().parent
SEEDS = (0, 1, 2)
VARIANTS = ("before", "after")


def main(runs: Path) -> int:
    figures, curves = {}, {}
    for variant in VARIANTS:
        for seed in SEEDS:
            name = f"{variant}-tail-seed{seed}"
            figures[name], curves[name] = run_figures(runs / name)
    comparison = {}
    for metric in (f"success_{w}" for w in WINDOWS):
        per = {v: {s: figures[f"{v}-tail-seed{s}"][metric] for s in SEEDS} for v in VARIANTS}
        full = compare(per, "before", "after")
        comparison[metric] = {key: full[key] for key in ("before", "after", "before_range",
                                                          "after_mean_within_before_range", "after_minus_before_paired")}
    document = {"what": "learning unchanged by the speed work: grasp_cell run --attempts 1000 --replay tail, "
                        "blocks, 8 objects, seeds 0-2; before = static_backdrop false + windowed_update false",
                "criterion": "after seeds' mean success within the before seeds' range, all 1000 and last 500",
                "runs": figures, "comparison": comparison}
    atomic_write_json(HERE / "summary.json", document)
    plot_curves(curves, HERE / "learning_check.png", dashed="before",
                title="before (dashed: whole-scene render, full-map updates) and after (solid)")
    for metric, c in comparison.items():
        print(f"{metric}: before {c['before']['mean']:.3f} (range {c['before_range'][0]:.3f}-{c['before_range'][1]:.3f}),"
              f" after {c['after']['mean']:.3f}, within: {c['after_mean_within_before_range']}; paired after - before "
              f"{c['after_minus_before_paired']['mean']:+.3f} {c['after_minus_before_paired']['ci95']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("runs/learning-check")))
