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

from cell_contract.run_tables import commands
from grasp_cell.cell.run import RunSpec, run_cell
from grasp_cell.cell.run_directory import RunDirectory
from grasp_sim_node.sim_bench import replayed_actions_per_s


def _median(rows: list[dict], column: str) -> float | None:
    values = [float(r[column]) for r in rows if r.get(column) not in (None, "")]
    return round(statistics.median(values), 2) if values else None


def timed_span(rows: list[dict], warmup: int) -> dict | None:
    """Grasps and actions between the `warmup`-th and the last row of attempts.csv and the wall seconds between
    them (None: fewer than two rows after the warm-up)."""
    timed = rows[warmup:]
    if len(timed) < 2:
        return None
    return {"wall_s": float(timed[-1]["wall_time"]) - float(timed[0]["wall_time"]),
            "grasps": sum(1 for r in timed[1:] if r["primitive"] == "grasp" and r["executed"] in ("True", "true", "1")),
            "actions": len(timed) - 1, "rows": timed}


def timed_cell_run(attempts: int, warmup: int, seed: int, view: bool = False) -> tuple[dict | None, dict, int]:
    """A fresh training cell (default parameters; `view`: the viewer beside it) for `attempts` grasps: its
    timed_span, its summary and how many actions attempts.csv holds."""
    with tempfile.TemporaryDirectory(prefix="grasp_cell_bench_") as out:
        name = "cell"
        run_dir = Path(out) / name
        spec = RunSpec(name=name, attempts=attempts, out=Path(out), view=view, node_params={
            "grasp_sim_node": {"seed": seed},
            "heightmap_node": {},
            "policy_node": {"seed": seed, "run_dir": str(run_dir.resolve())},
        })
        summary = run_cell(spec, show_progress=sys.stderr.isatty())
        run = RunDirectory(run_dir)
        rows, outcomes = run.read_attempts(missing_ok=True), run.read_outcomes(missing_ok=True)
    span = timed_span(rows, warmup)
    if span is not None:
        span["outcomes"] = outcomes[:len(rows)]  # the sim's own record of each command, at full precision
    return span, summary, len(rows)


def bench_figures(attempts: int = 100, warmup: int = 10, seed: int = 0) -> dict:
    span, summary, actions_run = timed_cell_run(attempts, warmup, seed)
    if span is None:
        return {"error": f"the cell completed {actions_run} actions: too few to time ({summary.get('error')})"}
    wall, grasps, actions, timed = span["wall_s"], span["grasps"], span["actions"], span["rows"]
    # every command from the cell's first, as its sim recorded them (attempts.csv rounds them), on the scene the
    # sim began with: the sim alone on the very same work
    run = span["outcomes"]
    replayed = replayed_actions_per_s(commands(run), seed, untimed_before=len(run) - actions,
                                      expected_successes=[r["success"] == "true" for r in run])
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
        "sim_alone_on_the_cells_actions": dict(
            replayed, reference_note="the sim alone (one process, no ROS) executing the cell's commands in order from "
                                     "its first, on the scene the cell's sim began with, each with its s' render, the "
                                     "timed actions timed: the sim's rate on the very work this cell did (outcomes "
                                     "reproduced: outcomes_as_in_the_cell)"),
    }
