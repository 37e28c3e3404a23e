"""Steps and CPU time of each phase of the scripted grasps and pushes of grasp_sim_node.outcome_study.

Run from the repository root: `python results/physics-steps/phases.py '{"sleeping": false}' [seeds]`. Prints, per
grasp and per push, the physics steps and CPU ms (process time) of each phase, and the IK solutions' share.
"""

from __future__ import annotations

import collections
import json
import sys
import time


from grasp_sim_node import arm as arm_module
from grasp_sim_node.cell import CellConfig, GraspCell
from grasp_sim_node.outcome_study import execute, scripted_command, scripted_policy

totals = collections.defaultdict(lambda: [0, 0.0, 0])  # phase -> steps, CPU s, IK solutions
phase = ["scene"]


def _in_phase(label_of, function):
    def wrapped(*args, **kwargs):
        outer = phase[0]
        phase[0] = label_of(outer, *args, **kwargs)
        try:
            return function(*args, **kwargs)
        finally:
            phase[0] = outer
    return wrapped


def _instrument() -> None:
    step, solve = GraspCell.step, arm_module.PandaArm.solve_ik

    def timed_step(self, count):
        start = time.process_time()
        step(self, count)
        totals[phase[0]][0] += count
        totals[phase[0]][1] += time.process_time() - start

    def timed_solve(self, *args):
        start = time.process_time()
        solution = solve(self, *args)
        totals[phase[0]][1] += time.process_time() - start
        totals[phase[0]][2] += 1
        return solution

    GraspCell.step, arm_module.PandaArm.solve_ik = timed_step, timed_solve
    GraspCell.grasp = _in_phase(lambda outer, *a, **k: "grasp", GraspCell.grasp)
    GraspCell.push = _in_phase(lambda outer, *a, **k: "push", GraspCell.push)
    GraspCell.settle = _in_phase(lambda outer, *a, **k: f"{outer}: settle", GraspCell.settle)
    GraspCell.reset_scene = _in_phase(lambda outer, *a, **k: f"{outer}: new scene", GraspCell.reset_scene)
    arm = arm_module.PandaArm
    arm.move_to = _in_phase(lambda outer, self, pos, ori, steps, fn, stop_when=None, **k:
                            f"{outer}: move {steps}{' guarded' if stop_when else ''}", arm.move_to)
    arm.set_fingers = _in_phase(lambda outer, self, opening, steps, fn, **k: f"{outer}: fingers {steps}", arm.set_fingers)
    arm.reachable_closing_yaw = _in_phase(lambda outer, *a: f"{outer}: choose yaw", arm.reachable_closing_yaw)
    arm.teleport_to = _in_phase(lambda outer, *a: f"{outer}: teleport", arm.teleport_to)


def main() -> None:
    changes = json.loads(sys.argv[1]) if len(sys.argv) > 1 else {}
    seeds = [int(s) for s in sys.argv[2:]] or [100, 101, 102, 103]
    _instrument()
    counts = collections.Counter()
    for seed in seeds:
        cell = GraspCell(CellConfig(seed=seed, **changes))
        policy = scripted_policy(seed)
        for k in range(30):
            command = scripted_command(cell, policy, k)
            execute(cell, command)
            counts[command[0]] += 1
        cell.close()
    print(f"changes {changes}, seeds {seeds}: {counts['grasp']} grasps, {counts['push']} pushes")
    print_phase_tables(counts)


def print_phase_tables(counts) -> None:
    """Each phase's steps, CPU ms and IK solutions per grasp and per push (`counts`: primitives executed)."""
    for primitive in ("grasp", "push"):
        n = counts[primitive]
        if not n:
            continue
        rows = sorted((k, v) for k, v in totals.items() if k.startswith(primitive))
        print(f"| {primitive} phase | steps per {primitive} | CPU ms per {primitive} | IK solutions per {primitive} |")
        print("|---|---|---|---|")
        for name, (steps, cpu, ik) in rows:
            print(f"| {name} | {steps / n:.1f} | {1e3 * cpu / n:.1f} | {ik / n:.1f} |")
        steps, cpu, ik = (sum(v[i] for _, v in rows) for i in range(3))
        print(f"| all | {steps / n:.1f} | {1e3 * cpu / n:.1f} | {ik / n:.1f} |\n")


if __name__ == "__main__":
    main()
