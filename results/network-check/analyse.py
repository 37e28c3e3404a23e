"""Does a cheaper network learn as well as the rotated-input one? (protocol.md here, fixed before the runs)

    .venv/bin/python results/network-check/analyse.py runs/network-check    # or results/network-check/runs

3 training seeds x 1000 grasp attempts each way, tail replay, blocks, fp32. Copies each finished run's tables
(attempts.csv, metrics.csv, outcomes.csv, summary.json) to runs/ here, and writes summary.json and
network_check.png. The criterion: on all 1000 attempts and on the last 500, the candidate seeds' mean is at least
the lowest rotated-input seed, and the paired mean difference is not below -3 points. The shared-trunk candidates
stopped before (protocol.md) are reported with the attempts they ran.
"""

from __future__ import annotations

import sys
from pathlib import Path

from cell_contract.files import atomic_write_json
from grasp_cell.study.paired_runs import equal_or_better, keep_tables, plot_curves, print_check, run_figures

HERE = Path(__file__).resolve().parent
SEEDS = (0, 1, 2)
REFERENCE, CANDIDATE = "small", "narrow"
STOPPED = ("shared1-tail-seed0", "shared2-tail-seed0", "shared3-tail-seed0", "shared4-tail-seed0-stopped",
           "shared4-tail-seed1-stopped")  # the shared-trunk candidates before (protocol.md)
LOSS_POINTS = -0.03


def main(runs: Path) -> int:
    figures, curves = {}, {}
    for variant in (REFERENCE, CANDIDATE):
        for seed in SEEDS:
            name = f"{variant}-tail-seed{seed}"
            if not (runs / name / "summary.json").is_file():
                print(f"{name}: not finished")
                continue
            keep_tables(runs / name, HERE)
            figures[name], curves[name] = run_figures(runs / name, extra_ms=("decision_ms",))
    stopped = {}
    for name in STOPPED:
        if (runs / name / "summary.json").is_file():
            keep_tables(runs / name, HERE)
            stopped[name], _ = run_figures(runs / name, extra_ms=("decision_ms",))
    done, comparison = equal_or_better(figures, lambda v, s: f"{v}-tail-seed{s}", REFERENCE, CANDIDATE, SEEDS, LOSS_POINTS)
    document = {
        "what": "grasp_cell run --attempts 1000 --replay tail, blocks, 8 objects, fp32, seeds 0-2: the rotated-input "
                "network at half the channels (narrow, 1.08 GMAC a decision) against it at full width (small, 4.10)",
        "criterion": "on all 1000 and the last 500: narrow seeds' mean >= the lowest small seed, and the paired mean "
                     "difference >= -3 points",
        "seeds_compared": done, "runs": figures, "comparison": comparison, "stopped_candidates": stopped,
    }
    atomic_write_json(HERE / "summary.json", document)
    if curves:
        plot_curves(curves, HERE / "network_check.png", dashed=REFERENCE,
                    title="rotated-input network, width 32 (small, dashed) and 16 (narrow, solid), tail replay, blocks")
    print_check(figures, comparison, REFERENCE, CANDIDATE)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(Path(sys.argv[1]) if len(sys.argv) > 1 else HERE / "runs"))
