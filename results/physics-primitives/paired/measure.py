"""The paired measurement of protocol.md: every command of a learning run executed from the same world state by
today's physics and by each candidate, in forked children. One table per run (`pairs-seedS.csv`, a row per command);
a table already written is kept, so a study resumes run by run.

Run from the repository root: `python results/physics-primitives/paired/measure.py [RUNS_DIR]`, where RUNS_DIR holds
seed10/, seed11/ and seed12/ with their outcomes.csv (default: learning-runs/ here, the runs protocol.md names).
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

from cell_contract.files import atomic_write_csv
from cell_contract.run_tables import OUTCOMES_CSV, commands, read_table
from grasp_sim_node.cell import CellConfig, GraspCell
from grasp_sim_node.outcome_study import execute

HERE = Path(__file__).resolve().parent
SEEDS = (10, 11, 12)
SETTINGS = {
    "null": {},  # today's physics, in a child like the others: the validity check and the CPU reference
    "empty_lift": {"empty_close_skips_lift": True},
    "no_retreat": {"push_retreat": False},
}


def executed(cell: GraspCell, command) -> dict:
    """`command` on `cell` as it stands: the outcome's counted fields, its CPU time and every object's position."""
    start = time.process_time()
    outcome = execute(cell, command)
    cpu_s = time.process_time() - start
    return dict(executed=bool(outcome.executed), success=bool(outcome.success), removed=outcome.objects_removed,
                reset=bool(outcome.scene_reset), cpu_s=cpu_s,
                objects={str(o.object_id): list(map(float, cell.object_pose(o)[0])) for o in cell.objects})


def in_child(cell: GraspCell, changes: dict, command) -> dict:
    """`executed` in a forked copy of this process: the same world, bit for bit, under `changes`."""
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: report and leave without running the parent's exit handlers
        try:
            os.close(read_end)
            cell.config = replace(cell.config, **changes)
            data = json.dumps(executed(cell, command)).encode()
            with os.fdopen(write_end, "wb") as out:
                out.write(data)
        finally:
            os._exit(0)
    os.close(write_end)
    with os.fdopen(read_end, "rb") as pipe:
        data = pipe.read()
    os.waitpid(pid, 0)
    if not data:
        raise RuntimeError(f"the {changes} child of {command} reported nothing")
    return json.loads(data)


def largest_shift(objects: dict, reference: dict) -> float:
    """The farthest any object ended from where it ended in `reference` (m); inf when the scenes hold other objects."""
    if objects.keys() != reference.keys():
        return float("inf")
    return max((sum((a - b) ** 2 for a, b in zip(objects[i], reference[i])) ** 0.5 for i in objects), default=0.0)


def paired_run(seed: int, run_commands) -> list[dict]:
    """One row per command: each setting's outcome and CPU, how far its scene ended from `null`'s, and whether
    `null` equalled the driving cell exactly (protocol.md's validity check)."""
    cell = GraspCell(CellConfig(seed=seed))
    rows = []
    try:
        for k, command in enumerate(run_commands):
            results = {name: in_child(cell, changes, command) for name, changes in SETTINGS.items()}
            driving = executed(cell, command)
            row = {"k": k, "primitive": command[0],
                   "null_exact": {key: v for key, v in results["null"].items() if key != "cpu_s"}
                   == {key: v for key, v in driving.items() if key != "cpu_s"}}
            null_objects = results["null"]["objects"]
            for name, result in results.items():
                row[name] = dict(result, shift_vs_null_m=largest_shift(result.pop("objects"), null_objects))
            rows.append(row)
            if k % 50 == 0:
                print(f"seed {seed}: {k}/{len(run_commands)}", flush=True)
    finally:
        cell.close()
    return rows


FIELDS = ("executed", "success", "removed", "reset", "cpu_s", "shift_vs_null_m")
COLUMNS = ["k", "primitive", "null_exact"] + [f"{name}_{field}" for name in SETTINGS for field in FIELDS]


def write_pairs(path: Path, rows: list[dict]) -> None:
    """`paired_run`'s rows as a table: booleans 0/1, one column per setting and field."""
    def cell(value):
        return int(value) if isinstance(value, bool) else value
    flat = [{"k": r["k"], "primitive": r["primitive"], "null_exact": int(r["null_exact"]),
             **{f"{name}_{field}": cell(r[name][field]) for name in SETTINGS for field in FIELDS}} for r in rows]
    atomic_write_csv(path, COLUMNS, flat)


def read_pairs(path: Path) -> list[dict]:
    """`write_pairs`'s table back as rows of `paired_run`'s shape."""
    def value(field, text):
        return float(text) if field in ("cpu_s", "shift_vs_null_m") else int(text)
    return [{"k": int(r["k"]), "primitive": r["primitive"], "null_exact": r["null_exact"] == "1",
             **{name: {field: value(field, r[f"{name}_{field}"]) for field in FIELDS} for name in SETTINGS}}
            for r in read_table(path)]


def main(runs_dir: Path) -> None:
    for seed in SEEDS:
        path = HERE / f"pairs-seed{seed}.csv"
        if path.exists():
            continue
        run_commands = commands([r for r in read_table(runs_dir / f"seed{seed}" / OUTCOMES_CSV)
                                 if r["executed"] == "1"])
        write_pairs(path, paired_run(seed, run_commands))
        print(f"seed {seed}: {len(run_commands)} commands written", flush=True)


if __name__ == "__main__":
    main(Path(sys.argv[1]) if sys.argv[1:] else HERE / "learning-runs")
