"""Does the learner thread learn as well as inline learning? (protocol.md here, fixed before the runs)

    .venv/bin/python results/learner-check/analyse.py runs/learner-check    # or results/learner-check/runs

3 training seeds x 1000 grasp attempts, narrow network, tail replay, blocks, fp32. The learner-thread runs
(thread-tail-seedS) are copied to runs/ here with their tables; the inline runs are the network check's narrow
seeds (results/network-check/runs/narrow-tail-seedS). Writes summary.json and learner_check.png. The criterion:
on all 1000 attempts and on the last 500, the thread seeds' mean is at least the lowest inline seed, and the
paired mean difference is not below -3 points. The comparison needs at least two finished seed pairs.
"""

from __future__ import annotations

import sys
from pathlib import Path

from cell_contract.files import atomic_write_json
from cell_contract.run_tables import read_document
from grasp_cell.study.paired_runs import WINDOWS, equal_or_better, keep_tables, plot_curves, print_check, run_figures

HERE = Path(__file__).resolve().parent
INLINE_RUNS = HERE.parent / "network-check" / "runs"
SEEDS = (0, 1, 2)
REFERENCE, CANDIDATE = "inline", "thread"
LOSS_POINTS = -0.03
MIN_RATIO = 0.95  # a learner below this share of the asked replay ratio: the host was too slow (protocol.md)


def run_dir(variant: str, seed: int, runs: Path) -> Path:
    return INLINE_RUNS / f"narrow-tail-seed{seed}" if variant == REFERENCE else runs / f"thread-tail-seed{seed}"


def main(runs: Path) -> int:
    figures, curves = {}, {}
    for variant in (REFERENCE, CANDIDATE):
        for seed in SEEDS:
            path, name = run_dir(variant, seed, runs), f"{variant}-seed{seed}"
            if not (path / "summary.json").is_file():
                print(f"{name}: not finished")
                continue
            if variant == CANDIDATE:
                keep_tables(path, HERE)
            figures[name], curves[name] = run_figures(path, extra_ms=("decision_ms",))
            learner = read_document(path / "summary.json").get("learner") or {}
            if variant == CANDIDATE:
                ratio = learner.get("achieved_updates_per_attempt")
                figures[name].update(learner=learner, host_too_slow=ratio is None or ratio < MIN_RATIO)
    done, comparison = equal_or_better(figures, lambda v, s: f"{v}-seed{s}", REFERENCE, CANDIDATE, SEEDS, LOSS_POINTS)
    document = {
        "what": "grasp_cell run --attempts 1000 --replay tail, narrow, blocks, 8 objects, fp32, seeds 0-2: learning on "
                "the policy's learner thread against learning inline (the network check's narrow runs)",
        "criterion": "on all 1000 and the last 500: the thread seeds' mean >= the lowest inline seed, and the paired "
                     "mean difference >= -3 points",
        "seeds_compared": done, "runs": figures, "comparison": comparison,
    }
    atomic_write_json(HERE / "summary.json", document)
    if curves:
        plot_curves(curves, HERE / "learner_check.png", dashed=REFERENCE,
                    title="narrow, tail replay, blocks: inline learning (dashed), the learner thread (solid)")
    print_check(figures, comparison, REFERENCE, CANDIDATE, done, WINDOWS)
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1]) if len(sys.argv) > 1 else HERE / "runs"))
