"""The decision's thread count in a learning cell: per-run figures of short training runs, as summary.json.

Run from the repository root: `python results/thread-chooser/analyse.py RUNS_DIR`, over run directories named
`<setting>-<round>` (`grasp_cell run --attempts 120 --out RUNS_DIR --name <setting>-<round> [--params ...]`).
Each run's first 10 actions are left out, as the bench leaves them out.
"""

from __future__ import annotations

import statistics
import sys
from pathlib import Path

from cell_contract.files import atomic_write_json
from cell_contract.run_tables import ATTEMPTS_CSV, read_table

HERE = Path(__file__).resolve().parent


def figures(run: Path) -> dict:
    rows = read_table(run / ATTEMPTS_CSV)[10:]
    decisions = sorted(float(r["decision_ms"]) for r in rows)
    updates = [float(r["update_ms"]) for r in rows if r["update_ms"] not in ("", "nan")]
    wall = [float(r["wall_time"]) for r in rows]
    return {"actions": len(rows), "pushes": sum(r["primitive"] == "push" for r in rows),
            "decision_ms_median": round(statistics.median(decisions), 1),
            "decision_ms_p90": round(decisions[int(0.9 * (len(decisions) - 1))], 1),
            "update_ms_median": round(statistics.median(updates), 1),
            "actions_per_s": round((len(wall) - 1) / (wall[-1] - wall[0]), 2)}


def main(runs_dir: str) -> None:
    runs = sorted(p for p in Path(runs_dir).iterdir() if (p / ATTEMPTS_CSV).exists())
    per_run = {run.name: figures(run) for run in runs}
    for name, fig in per_run.items():
        print(f"{name:14s} {fig}")
    atomic_write_json(HERE / "summary.json", per_run)


if __name__ == "__main__":
    main(sys.argv[1])
