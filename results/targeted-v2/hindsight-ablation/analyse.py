"""Hindsight relabelling, with and without: the two frozen networks' targeted tests side by side.

    .venv/bin/python results/targeted-v2/hindsight-ablation/analyse.py

Reads the two benchmark.json files of `grasp_cell targeted-benchmark` (the shipped network, trained with
hindsight: test/policy-deep-identifier; the same training without it: test/no-hindsight), writes summary.json
here: both rows and, per test seed, with minus without, as a paired mean with its t interval over the 5 test
seeds (grasp_cell.intervals.paired_difference). One training seed each way: the interval covers the test
scenes, not the spread between training runs.
"""

from __future__ import annotations

import json
from pathlib import Path

from cell_contract.files import atomic_write_json
from grasp_cell.intervals import paired_difference

HERE = Path(__file__).resolve().parent
ROWS = {"with_hindsight": HERE.parent / "test" / "policy-deep-identifier" / "benchmark.json",
        "without_hindsight": HERE.parent / "test" / "no-hindsight" / "benchmark.json"}
METRICS = ("success_ratio", "target_hit_per_grasp", "wrong_lifts_per_grasp", "actions_per_success")


def per_seed(document: dict, metric: str) -> dict[int, float]:
    return {int(seed): scores[metric] for seed, scores in document["per_seed"].items()}


def main() -> int:
    documents = {name: json.loads(path.read_text()) for name, path in ROWS.items()}
    rows = {name: {m: doc["summary"][m] for m in METRICS} for name, doc in documents.items()}
    differences = {}
    for metric in METRICS:
        diff = paired_difference(per_seed(documents["with_hindsight"], metric),
                                 per_seed(documents["without_hindsight"], metric))
        differences[metric] = {"mean": round(diff["mean"], 4), "ci95": [round(v, 4) for v in diff["ci95"]],
                               "seeds": diff["seeds"]}
    summary = {"what": "hindsight relabelling: the targeted test with and without it (one training seed each)",
               "rows": rows, "with_minus_without": differences,
               "by_target": {name: doc["summary"]["success_by_target"] for name, doc in documents.items()},
               "sources": {name: str(path.relative_to(HERE.parent)) for name, path in ROWS.items()}}
    atomic_write_json(HERE / "summary.json", summary)
    for metric, diff in differences.items():
        print(f"{metric}: with {rows['with_hindsight'][metric]['mean']}, without {rows['without_hindsight'][metric]['mean']}; "
              f"with - without {diff['mean']} {diff['ci95']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
