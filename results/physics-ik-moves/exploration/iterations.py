"""protocol.md's table: every IK solution of the first 60 commands of a learning run (seed 0, outcomes-seed0.csv),
recorded with the arm state it started from, then solved again from that state with fewer iterations.

Run from the repository root: `python results/physics-ik-moves/exploration/iterations.py`.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pybullet as p

from cell_contract.run_tables import commands, read_table
from grasp_sim_node.arm import ARM_JOINTS, FINGER_JOINTS, TOOL_LINK
from grasp_sim_node.cell import CellConfig, GraspCell
from grasp_sim_node.outcome_study import execute

HERE = Path(__file__).resolve().parent
COMMANDS = 60


def recorded_solutions(cell: GraspCell, run_commands) -> list[tuple[str, list, tuple, tuple]]:
    """(kind, joint state, position, orientation) of every solution: kind "pose" inside PandaArm._ik_pose
    (teleport, reach checks: from afar), "move" otherwise (along a Cartesian move)."""
    arm, solutions, in_pose = cell.arm, [], [False]
    solve, pose = arm.solve_ik, arm._ik_pose

    def recording_solve(position, orientation, iterations=None):
        state = [s[0] for s in p.getJointStates(arm.body, list(ARM_JOINTS) + list(FINGER_JOINTS),
                                                physicsClientId=arm.client)]
        solutions.append(("pose" if in_pose[0] else "move", state, tuple(position), tuple(orientation)))
        return solve(position, orientation, iterations)

    def marked_pose(position, orientation):
        in_pose[0] = True
        try:
            return pose(position, orientation)
        finally:
            in_pose[0] = False

    arm.solve_ik, arm._ik_pose = recording_solve, marked_pose
    for command in run_commands:
        execute(cell, command)
    arm.solve_ik, arm._ik_pose = solve, pose
    return solutions


def main() -> None:
    run_commands = commands([r for r in read_table(HERE / "outcomes-seed0.csv") if r["executed"] == "1"])[:COMMANDS]
    cell = GraspCell(CellConfig(seed=0))
    arm, client = cell.arm, cell.arm.client
    joints = list(ARM_JOINTS) + list(FINGER_JOINTS)

    def set_state(state):
        for joint, angle in zip(joints, state):
            p.resetJointState(arm.body, joint, angle, physicsClientId=client)

    def solve(position, orientation, iterations):
        return np.array(p.calculateInverseKinematics(
            arm.body, TOOL_LINK, position, orientation, lowerLimits=arm._ik_low, upperLimits=arm._ik_high,
            jointRanges=arm._ik_range, restPoses=arm._ik_rest, maxNumIterations=iterations, residualThreshold=1e-4,
            physicsClientId=client)[:len(ARM_JOINTS)])

    solutions = recorded_solutions(cell, run_commands)
    print(f"{len(solutions)} solutions: {sum(k == 'move' for k, *_ in solutions)} along a move")
    reference = []
    for _, state, position, orientation in solutions:
        set_state(state)
        reference.append(solve(position, orientation, 50))
    for kind, counts in (("move", (50, 30, 20, 10)), ("pose", (50, 20))):
        for iterations in counts:
            seconds, tool_errors, joint_errors = 0.0, [], []
            for (k, state, position, orientation), answer in zip(solutions, reference):
                if k != kind:
                    continue
                set_state(state)
                start = time.perf_counter()
                solution = solve(position, orientation, iterations)
                seconds += time.perf_counter() - start
                joint_errors.append(np.abs(solution - answer).max())
                set_state(list(solution) + [0.04, 0.04])
                tool_errors.append(np.linalg.norm(arm.tool_pose()[0] - np.array(position)))
            n = len(tool_errors)
            print(f"{kind} {iterations:2d} iterations: {1e6 * seconds / n:4.0f} us; tool from target "
                  f"{1e3 * np.median(tool_errors):.2f} / {1e3 * np.percentile(tool_errors, 90):.2f} mm; joints from "
                  f"the 50-iteration answer {np.median(joint_errors):.3f} / {np.percentile(joint_errors, 90):.3f} rad")
    cell.close()


if __name__ == "__main__":
    main()
