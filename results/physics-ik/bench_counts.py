"""The work in `grasp_cell bench`'s physics-per-grasp procedure (../physics-steps/bench_cpu.py's 30 scripted grasps),
counted rather than timed, so two checkouts compare exactly however loaded the machine: physics steps, awake
object-steps (an object whose pose changed in a step) and IK solutions per grasp. Prints one JSON line.

Run with the checkout to measure on PYTHONPATH: `python results/physics-ik/bench_counts.py`.
"""

import json
import math

import pybullet as p

from grasp_sim_node import arm as arm_module
from grasp_sim_node.cell import CellConfig, GraspCell

counts = {"steps": 0, "awake_object_steps": 0, "ik_solutions": 0}
step, solve = GraspCell.step, arm_module.PandaArm.solve_ik


def counted_step(self, count):
    for _ in range(count):
        before = [p.getBasePositionAndOrientation(o.body, physicsClientId=self.client) for o in self.objects]
        step(self, 1)
        counts["steps"] += 1
        counts["awake_object_steps"] += sum(b != p.getBasePositionAndOrientation(o.body, physicsClientId=self.client)
                                            for b, o in zip(before, self.objects))


def counted_solve(self, *args):
    counts["ik_solutions"] += 1
    return solve(self, *args)


cell = GraspCell(CellConfig(seed=0))
GraspCell.step, arm_module.PandaArm.solve_ik = counted_step, counted_solve
successes = 0
for i in range(30):
    obj = cell.objects[i % len(cell.objects)]
    (x, y, z), _ = cell.object_pose(obj)
    successes += cell.grasp(x, y, z + obj.scale[2] / 2, math.pi / 4 * (i % 4)).success
cell.close()
print(json.dumps({**{f"{k}_per_grasp": round(v / 30, 1) for k, v in counts.items()}, "grasp_success": successes / 30}))
