"""The whole cell's speed for `grasp_cell bench`: grasp attempts/s of `grasp_cell run` with training.

The three nodes run as processes on a private DDS domain (as `grasp_cell run` starts them), default
parameters, for `attempts` grasp attempts; the rate is taken from the policy's attempts.csv between the
`warmup`-th and the last action, so start-up (imports, DDS discovery, the first scene) is left out.
"""

from __future__ import annotations

import statistics
import sys
import tempfile
from pathlib import Path

from grasp_cell.cell.run import RunSpec, run_cell
from grasp_cell.cell.run_directory import RunDirectory


def _median(rows: list[dict], column: str) -> float | None:
    values = [float(r[column]) for r in rows if r.get(column) not in (None, "")]
    return round(statistics.median(values), 2) if values else None


def bench_figures(attempts: int = 100, warmup: int = 10, seed: int = 0) -> dict:
    with tempfile.TemporaryDirectory(prefix="grasp_cell_bench_") as out:
        name = "cell"
        run_dir = Path(out) / name
        spec = RunSpec(name=name, attempts=attempts, out=Path(out), node_params={
            "grasp_sim_node": {"seed": seed},
            "heightmap_node": {},
            "policy_node": {"seed": seed, "run_dir": str(run_dir.resolve())},
        })
        summary = run_cell(spec, show_progress=sys.stderr.isatty())
        rows = RunDirectory(run_dir).read_attempts(missing_ok=True)
    timed = rows[warmup:]
    if len(timed) < 2:
        return {"error": f"the cell completed {len(rows)} actions: too few to time ({summary.get('error')})"}
    wall = float(timed[-1]["wall_time"]) - float(timed[0]["wall_time"])
    grasps = sum(1 for r in timed[1:] if r["primitive"] == "grasp" and r["executed"] in ("True", "true", "1"))
    actions = len(timed) - 1
    return {
        "cell_grasp_attempts_per_s": {
            "value": round(grasps / wall, 2), "actions_per_s": round(actions / wall, 2),
            "reference": 3.5, "comparison": ">=", "ok": grasps / wall >= 3.5,
            "reference_note": "target for the whole cell with training, unloaded; see bench 'limits' for its ratio "
                              "to sim_only_grasp_attempts_per_s and to the parts spread over the cores",
            "grasp_attempts_timed": grasps, "actions_timed": actions, "pushes_timed": actions - grasps,
            "decision_ms_median": _median(timed, "decision_ms"), "update_ms_median": _median(timed, "update_ms"),
            "success_rate": summary.get("success_rate"),
        },
    }
