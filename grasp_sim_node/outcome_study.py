"""Outcome distribution of one scripted action sequence under two physics settings, the same seeds.

A setting that saves physics steps or solver work is only worth having if what the cell reports does not
change: this drives `GraspCell`s of each setting through the same seeds with the same scripted policy
(grasp a random object's top centre at a random yaw; every fourth action a push across a random object)
and compares grasp success, objects lifted per scene, push success and the CPU time per action. The
scripted choices come from a per-seed generator, so each setting sees the same decisions until its
scenes diverge. Run: `python -m grasp_sim_node.outcome_study --change solver_iterations=20 --out FILE`.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import fields

import numpy as np

from cell_contract.files import atomic_write_json

from .cell import CellConfig, GraspCell


def wilson_interval(successes: int, trials: int, z: float = 1.96) -> tuple[float, float]:
    if trials == 0:
        return math.nan, math.nan
    rate = successes / trials
    denominator = 1 + z * z / trials
    centre = (rate + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(rate * (1 - rate) / trials + z * z / (4 * trials * trials)) / denominator
    return centre - half, centre + half


def scripted_policy(seed: int) -> np.random.Generator:
    """The generator of the study's choices on `seed`'s scene."""
    return np.random.default_rng(10_000 + seed)


def scripted_command(cell: GraspCell, policy: np.random.Generator, k: int) -> tuple[str, float, float, float, float]:
    """The study's `k`-th command (primitive, x, y, z, yaw): a grasp of a random object's top centre at a random
    yaw, every fourth a push across it from 5 cm before its centre, 2 cm above the table."""
    target = cell.objects[int(policy.integers(len(cell.objects)))]
    (x, y, z), _ = cell.object_pose(target)
    yaw = float(policy.uniform(-math.pi, math.pi))
    if k % 4 == 3:
        back = 0.05 * np.array([math.cos(yaw), math.sin(yaw)])
        return "push", x - back[0], y - back[1], 0.02, yaw
    return "grasp", x, y, z + target.scale[2] / 2, yaw


def execute(cell: GraspCell, command: tuple[str, float, float, float, float]):
    """A (primitive, x, y, z, yaw) command on `cell`: its Outcome."""
    primitive, x, y, z, yaw = command
    return (cell.grasp if primitive == "grasp" else cell.push)(x, y, z, yaw)


def run_setting(changes: dict, seeds, actions: int) -> dict:
    grasps = successes = pushes = pushes_moved = 0
    cpu_s = 0.0
    per_seed = []
    for seed in seeds:
        cell = GraspCell(CellConfig(seed=seed, **changes))
        policy = scripted_policy(seed)
        seed_grasps = seed_successes = seed_pushes = seed_moved = 0
        seed_cpu_s = 0.0
        try:
            for k in range(actions):
                command = scripted_command(cell, policy, k)
                start = time.process_time()
                outcome = execute(cell, command)
                if command[0] == "push":
                    seed_pushes += 1
                    seed_moved += outcome.success
                else:
                    seed_grasps += outcome.executed
                    seed_successes += outcome.success
                seed_cpu_s += time.process_time() - start
        finally:
            cell.close()
        grasps, successes, pushes, pushes_moved = (grasps + seed_grasps, successes + seed_successes,
                                                   pushes + seed_pushes, pushes_moved + seed_moved)
        cpu_s += seed_cpu_s
        per_seed.append({"seed": seed, "grasps": seed_grasps, "grasp_successes": seed_successes,
                         "success_rate": round(seed_successes / max(1, seed_grasps), 4), "pushes": seed_pushes,
                         "pushes_moved": seed_moved, "cpu_s": round(seed_cpu_s, 3)})
    low, high = wilson_interval(successes, grasps)
    return {"changes": changes, "grasps": grasps, "grasp_success": round(successes / max(1, grasps), 4),
            "grasp_success_ci95": [round(low, 4), round(high, 4)], "pushes": pushes,
            "push_moved_an_object": round(pushes_moved / max(1, pushes), 4),
            "cpu_ms_per_action": round(1e3 * cpu_s / (grasps + pushes), 1), "per_seed": per_seed}


def _parse_changes(text: str) -> dict:
    types = {f.name: f.type for f in fields(CellConfig)}
    changes = {}
    for item in filter(None, text.split(",")):
        name, _, value = item.partition("=")
        if name not in types:
            raise SystemExit(f"unknown CellConfig field {name!r}")
        changes[name] = {"int": int, "float": float, "bool": lambda v: v.lower() in ("1", "true")}.get(types[name], str)(value)
    return changes


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--change", required=True, help="CellConfig fields of the new setting, e.g. solver_iterations=20")
    parser.add_argument("--base", default="", help="CellConfig fields of the reference setting (default: the defaults)")
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(100, 110)))
    parser.add_argument("--actions", type=int, default=40, help="actions per seed (every fourth a push)")
    parser.add_argument("--out", help="JSON results file")
    args = parser.parse_args(argv)
    report = {"seeds": args.seeds, "actions_per_seed": args.actions,
              "reference": run_setting(_parse_changes(args.base), args.seeds, args.actions),
              "candidate": run_setting(_parse_changes(args.change), args.seeds, args.actions)}
    ref, new = report["reference"], report["candidate"]
    report["grasp_success_difference"] = round(new["grasp_success"] - ref["grasp_success"], 4)
    report["cpu_ratio"] = round(new["cpu_ms_per_action"] / ref["cpu_ms_per_action"], 3)
    text = json.dumps(report, indent=2)
    if args.out:
        atomic_write_json(args.out, report)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
