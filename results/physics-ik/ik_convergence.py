"""How PyBullet's IK closes on a target: the tool's distance from it after N iterations, with the cell's null-space
arguments (`PandaArm.solve_ik`) and without them, and N one-iteration calls with the state reset in between.

Run from the repository root: `python results/physics-ik/ik_convergence.py`. The arm starts 8 steps after a
teleport 12 cm above the first object of the seed-0 scene; the target is 3 cm lower.
"""

from __future__ import annotations

import numpy as np
import pybullet as p

from grasp_sim_node.arm import ARM_JOINTS, TOOL_LINK, hand_orientation
from grasp_sim_node.cell import CellConfig, GraspCell


def main() -> None:
    cell = GraspCell(CellConfig(seed=0))
    arm, client = cell.arm, cell.client
    (x, y, _), _ = cell.object_pose(cell.objects[0])
    orientation = hand_orientation(0.3)
    arm.teleport_to((x, y, 0.14), orientation)
    cell.step(8)
    state = [s[0] for s in p.getJointStates(arm.body, ARM_JOINTS, physicsClientId=client)]
    target = np.array([x, y, 0.11])

    def set_joints(joints) -> None:
        for joint, angle in zip(ARM_JOINTS, joints):
            p.resetJointState(arm.body, joint, angle, physicsClientId=client)

    def error_mm(joints) -> float:
        set_joints(joints)
        error = 1e3 * float(np.linalg.norm(arm.tool_pose()[0] - target))
        set_joints(state)
        return error

    print("| iterations | with the null space (mm) | without (mm) |\n|---|---|---|")
    for n in (1, 5, 10, 20, 50, 100, 200):
        arm.ik_iterations = n
        free = p.calculateInverseKinematics(arm.body, TOOL_LINK, target, orientation, maxNumIterations=n,
                                            residualThreshold=1e-4, physicsClientId=client)[:7]
        print(f"| {n} | {error_mm(arm.solve_ik(target, orientation)):.3f} | {error_mm(free):.3f} |")
    arm.ik_iterations = 1
    for _ in range(50):
        joints = arm.solve_ik(target, orientation)
        set_joints(joints)
    print(f"\n50 one-iteration calls, the state reset to each result: {error_mm(joints):.3f} mm")
    cell.close()


if __name__ == "__main__":
    main()
