"""A physics change judged command by command: each command executed from the same world state by today's physics
and by each candidate setting.

Replaying commands once per setting lets each setting's scene drift from the first command on, and the outcomes of
such replays spread by chaos as widely as a small change's effect. Here a *driving* cell replays a run's commands
with today's physics, and before each command it forks. PyBullet's `p.DIRECT` world lives in the process's own
memory, so each child starts from the cell's world bit for bit; it switches to one setting (`GraspCell.reconfigure`),
executes the command, reports and exits. A child with no change (`null`) must end exactly where the driving cell
does: that is the check that the children start from the same world.

A study is a folder with its study.json (seeds, settings, margin) and its runs' outcomes.csv in learning-runs/:
`python -m grasp_sim_node.paired_study measure FOLDER` writes a table per run (resuming), `... analyse FOLDER` its
summary.json (results/physics-primitives/paired/, results/physics-ik-moves/).
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

from cell_contract.files import atomic_write_csv, atomic_write_json
from cell_contract.run_tables import commands as run_commands
from cell_contract.run_tables import read_table

from .cell import CellConfig, GraspCell
from .outcome_study import execute

FIELDS = ("executed", "success", "removed", "reset", "cpu_s", "shift_vs_null_m")
NULL = "null"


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
            cell.reconfigure(**changes)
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
        return math.inf
    return max((math.dist(objects[i], reference[i]) for i in objects), default=0.0)


def check_settings(settings: dict[str, dict]) -> None:
    """Settings map names to CellConfig changes and hold `null: {}`, the driving cell's physics in a child."""
    if settings.get(NULL) != {}:
        raise ValueError(f"settings must hold {NULL!r}: {{}} (the driving cell's physics in a child)")


def _without_cpu(result: dict) -> dict:
    return {key: value for key, value in result.items() if key != "cpu_s"}


def paired_run(seed: int, commands, settings: dict[str, dict], base: dict | None = None, log=print) -> list[dict]:
    """One row per command: each setting's outcome and CPU, how far its scene ended from `null`'s, and whether
    `null` equalled the driving cell exactly (`check_settings`); `base`: CellConfig changes of the driving cell,
    and so of `null` (default: the defaults)."""
    check_settings(settings)
    cell = GraspCell(CellConfig(seed=seed, **(base or {})))
    rows = []
    try:
        for k, command in enumerate(commands):
            results = {name: in_child(cell, changes, command) for name, changes in settings.items()}
            driving = executed(cell, command)
            row = {"k": k, "primitive": command[0], "null_exact": _without_cpu(results[NULL]) == _without_cpu(driving)}
            null_objects = results[NULL]["objects"]
            for name, result in results.items():
                row[name] = dict(result, shift_vs_null_m=largest_shift(result.pop("objects"), null_objects))
            rows.append(row)
            if k % 50 == 0:
                log(f"seed {seed}: {k}/{len(commands)}")
    finally:
        cell.close()
    return rows


def write_pairs(path: Path, rows: list[dict], names) -> None:
    """`paired_run`'s rows as a table: booleans 0/1, one column per setting and field."""
    columns = ["k", "primitive", "null_exact"] + [f"{name}_{field}" for name in names for field in FIELDS]
    flat = [{"k": r["k"], "primitive": r["primitive"], "null_exact": int(r["null_exact"]),
             **{f"{name}_{field}": int(v) if isinstance(v := r[name][field], bool) else v
                for name in names for field in FIELDS}} for r in rows]
    atomic_write_csv(path, columns, flat)


def read_pairs(path: Path, names) -> list[dict]:
    """`write_pairs`'s table back as rows of `paired_run`'s shape."""
    def value(field, text):
        return float(text) if field in ("cpu_s", "shift_vs_null_m") else int(text)
    return [{"k": int(r["k"]), "primitive": r["primitive"], "null_exact": r["null_exact"] == "1",
             **{name: {field: value(field, r[f"{name}_{field}"]) for field in FIELDS} for name in names}}
            for r in read_table(path)]


def paired_difference(pairs: list[tuple[bool, bool]]) -> dict:
    """(candidate, null) successes of the same commands: D = (b - c) / n, where b counts pairs where only the
    candidate succeeded and c those where only null did, with the 95 % interval
    D +- 1.96 sqrt((b + c) / n^2 - (b - c)^2 / n^3) (the paired-proportions Wald interval)."""
    n = len(pairs)
    b = sum(1 for cand, ref in pairs if cand and not ref)
    c = sum(1 for cand, ref in pairs if ref and not cand)
    if n == 0:
        return dict(n=0, b=0, c=0, difference=None, interval=None)
    d = (b - c) / n
    half = 1.96 * math.sqrt(max(0.0, (b + c) / n ** 2 - (b - c) ** 2 / n ** 3))
    return dict(n=n, b=b, c=c, null_share=round(sum(ref for _, ref in pairs) / n, 4),
                candidate_share=round(sum(cand for cand, _ in pairs) / n, 4),
                difference=round(d, 4), interval=[round(d - half, 4), round(d + half, 4)])


def _cpu_ratio(rows: list[dict], name: str) -> float:
    return sum(r[name]["cpu_s"] for r in rows) / sum(r[NULL]["cpu_s"] for r in rows)


def summarize(runs: dict[str, list[dict]], candidates, margin: float, scene_shift_m: float = 0.01) -> dict:
    """The validity check and, per candidate, its paired differences in grasp success and in pushes that moved an
    object (each interval inside +-margin to pass), the share of commands after which some object ended more
    than `scene_shift_m` from null's, and its CPU against null's over the same commands."""
    rows = [row for run_rows in runs.values() for row in run_rows]
    summary = dict(runs=list(runs), commands=len(rows), null_exact=all(r["null_exact"] for r in rows),
                   null_differs_at=[(run, r["k"]) for run, run_rows in runs.items() for r in run_rows
                                    if not r["null_exact"]])
    for name in candidates:
        figures = {}
        for primitive, label in (("grasp", "grasp_success"), ("push", "pushes_moved")):
            pairs = [(bool(r[name]["success"]), bool(r[NULL]["success"])) for r in rows
                     if r["primitive"] == primitive and r[NULL]["executed"] and r[name]["executed"]]
            figures[label] = paired_difference(pairs)
        inside = all(f["interval"] is not None and -margin <= f["interval"][0] and f["interval"][1] <= margin
                     for f in figures.values())
        summary[name] = dict(
            **figures,
            passes_paired_rule=bool(inside and summary["null_exact"]),
            scene_differs_share=round(sum(r[name]["shift_vs_null_m"] > scene_shift_m for r in rows)
                                      / max(1, len(rows)), 4),
            cpu_ratio_to_null=round(_cpu_ratio(rows, name), 3),
            cpu_ratio_by_run={run: round(_cpu_ratio(run_rows, name), 3) for run, run_rows in runs.items()},
            cpu_ms_per_action=round(1e3 * sum(r[name]["cpu_s"] for r in rows) / max(1, len(rows)), 1))
    summary["null_cpu_ms_per_action"] = round(1e3 * sum(r[NULL]["cpu_s"] for r in rows) / max(1, len(rows)), 1)
    return summary


def print_summary(summary: dict, candidates) -> None:
    print(f"{summary['commands']} commands over {', '.join(summary['runs'])}; null equals the driving cell exactly: "
          f"{summary['null_exact']}")
    print(f"null: {summary['null_cpu_ms_per_action']} ms CPU per action")
    for name in candidates:
        s = summary[name]
        for label in ("grasp_success", "pushes_moved"):
            f = s[label]
            if f["n"] == 0:
                print(f"{name:11s} {label:14s} n=0")
                continue
            print(f"{name:11s} {label:14s} n={f['n']:4d} null {f['null_share']:.3f} candidate {f['candidate_share']:.3f}"
                  f"  b={f['b']} c={f['c']}  D={f['difference']:+.4f} {f['interval']}")
        print(f"{name:11s} passes: {s['passes_paired_rule']}; scene differs after {s['scene_differs_share']:.1%} of "
              f"commands; CPU {s['cpu_ratio_to_null']}x null ({s['cpu_ratio_by_run']})")


# --- a study folder: study.json says what to run, the tables and summary.json land beside it -------------------
def _study(folder: Path) -> dict:
    """study.json: {"seeds": [...], "base": {CellConfig changes of the driving cell}, "settings": {"null": {},
    name: {changes}, ...}, "margin": 0.02}; the runs' outcomes.csv in learning-runs/seedS/."""
    study = json.loads((folder / "study.json").read_text())
    try:
        check_settings(study["settings"])
    except ValueError as error:
        raise SystemExit(f"{folder / 'study.json'}: {error}") from None
    return study


def measure(folder: Path) -> None:
    study = _study(folder)
    for seed in study["seeds"]:
        path = folder / f"pairs-seed{seed}.csv"
        if path.exists():  # a table already written is kept: a study resumes run by run
            continue
        rows = read_table(folder / "learning-runs" / f"seed{seed}" / "outcomes.csv")
        commands = run_commands([r for r in rows if r["executed"] == "1"])
        write_pairs(path, paired_run(seed, commands, study["settings"], study.get("base"),
                                     log=lambda line: print(line, flush=True)), study["settings"])
        print(f"seed {seed}: {len(commands)} commands written", flush=True)


def analyse(folder: Path) -> dict:
    study = _study(folder)
    names = list(study["settings"])
    runs = {f"seed{seed}": read_pairs(folder / f"pairs-seed{seed}.csv", names) for seed in study["seeds"]
            if (folder / f"pairs-seed{seed}.csv").exists()}
    candidates = [name for name in names if name != NULL]
    summary = summarize(runs, candidates, study["margin"])
    atomic_write_json(folder / "summary.json", summary)
    print_summary(summary, candidates)
    return summary


def main(argv=None) -> int:
    import argparse
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("action", choices=("measure", "analyse"))
    parser.add_argument("folder", type=Path, help="a study folder with its study.json")
    args = parser.parse_args(argv)
    (measure if args.action == "measure" else analyse)(args.folder)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
