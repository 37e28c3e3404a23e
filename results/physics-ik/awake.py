"""Awake objects and the cost of a step, per phase of outcome_study's scripted grasps and pushes.

Run from the repository root: `python results/physics-ik/awake.py '{"sleep_each_at_rest": false}' [seeds]`. An
object counts as awake in a step when its pose changed in it (a sleeping body is not integrated); CPU time is
process time, so read it as rough on a shared machine.
"""

from __future__ import annotations

import collections
import json
import sys
import time

import pybullet as p

from grasp_sim_node.cell import CellConfig, GraspCell
from grasp_sim_node.outcome_study import execute, scripted_command, scripted_policy
from measure import steps_script


def main() -> None:
    changes = json.loads(sys.argv[1]) if len(sys.argv) > 1 else {}
    seeds = [int(s) for s in sys.argv[2:]] or [100, 101, 102]
    phases = steps_script("phases")
    phases._instrument()
    by_awake = collections.defaultdict(lambda: [0, 0.0])  # awake objects -> steps, CPU s
    by_phase = collections.defaultdict(lambda: [0, 0.0, 0])  # phase -> steps, CPU s, awake object-steps
    step = GraspCell.step

    def counted_step(self, count):
        for _ in range(count):
            before = [p.getBasePositionAndOrientation(o.body, physicsClientId=self.client) for o in self.objects]
            start = time.process_time()
            step(self, 1)
            cpu = time.process_time() - start
            awake = sum(b != p.getBasePositionAndOrientation(o.body, physicsClientId=self.client)
                        for b, o in zip(before, self.objects))
            by_awake[awake][0] += 1
            by_awake[awake][1] += cpu
            row = by_phase[phases.phase[0]]
            row[0], row[1], row[2] = row[0] + 1, row[1] + cpu, row[2] + awake

    GraspCell.step = counted_step
    for seed in seeds:
        cell = GraspCell(CellConfig(seed=seed, **changes))
        policy = scripted_policy(seed)
        for k in range(30):
            execute(cell, scripted_command(cell, policy, k))
        cell.close()
    print(f"changes {changes}, seeds {seeds}\n| awake objects | steps | CPU ms per step |\n|---|---|---|")
    for awake, (steps, cpu) in sorted(by_awake.items()):
        print(f"| {awake} | {steps} | {1e3 * cpu / steps:.3f} |")
    print("\n| phase | steps | awake objects per step | CPU ms per step |\n|---|---|---|---|")
    for name, (steps, cpu, awake) in sorted(by_phase.items()):
        print(f"| {name} | {steps} | {awake / steps:.2f} | {1e3 * cpu / steps:.3f} |")


if __name__ == "__main__":
    main()
