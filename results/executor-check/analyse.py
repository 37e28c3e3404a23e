"""Does the cell learn as well when an external executor drives it? (protocol.md here, fixed before the runs)

    .venv/bin/python results/executor-check/analyse.py runs/executor-check    # or results/executor-check/runs

3 training seeds x 500 grasp attempts each way, tail replay, blocks, the default network: `--executor external`
(cell_executor asks the policy's service and drives the sim) against the built-in loop. The runs' tables are
copied to runs/ here. Writes summary.json and executor_check.png. The criterion: on all 500 attempts and on the
last 250, the external seeds' mean is at least the lowest built-in seed, and the paired mean difference is not
below -3 points. The comparison needs at least two finished seed pairs.
"""

from __future__ import annotations

import sys
from pathlib import Path

from cell_contract.files import atomic_write_json
from cell_contract.run_tables import read_document
from grasp_cell.study.paired_runs import equal_or_better, keep_tables, plot_curves, print_check, run_figures

HERE = Path(__file__).resolve().parent
SEEDS = (0, 1, 2)
REFERENCE, CANDIDATE = "builtin", "external"
WINDOWS = {"all": (0, 500), "last250": (250, 500)}
LOSS_POINTS = -0.03


def main(runs: Path) -> int:
    figures, curves = {}, {}
    for variant in (REFERENCE, CANDIDATE):
        for seed in SEEDS:
            name = f"{variant}-seed{seed}"
            path = runs / name
            if not (path / "summary.json").is_file():
                print(f"{name}: not finished")
                continue
            keep_tables(path, HERE)
            figures[name], curves[name] = run_figures(path, WINDOWS, extra_ms=("decision_ms",))
            summary = read_document(path / "summary.json")
            figures[name].update(learner=summary.get("learner") or {}, executor=summary.get("executor"))
    done, comparison = equal_or_better(figures, lambda v, s: f"{v}-seed{s}", REFERENCE, CANDIDATE, SEEDS,
                                       LOSS_POINTS, WINDOWS)
    document = {
        "what": "grasp_cell run --attempts 500 --replay tail, blocks, 8 objects, the default network, seeds 0-2: "
                "driven by cell_executor over the policy's service against the built-in loop",
        "criterion": "on all 500 and the last 250: the external seeds' mean >= the lowest built-in seed, and the "
                     "paired mean difference >= -3 points",
        "seeds_compared": done, "runs": figures, "comparison": comparison,
    }
    atomic_write_json(HERE / "summary.json", document)
    if curves:
        plot_curves(curves, HERE / "executor_check.png", dashed=REFERENCE, window=50,
                    title="tail replay, blocks: the built-in loop (dashed), an external executor (solid)")
    print_check(figures, comparison, REFERENCE, CANDIDATE, done, WINDOWS)
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1]) if len(sys.argv) > 1 else HERE / "runs"))
