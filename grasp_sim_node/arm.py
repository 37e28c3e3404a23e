"""A Franka Panda from pybullet_data, driven by position-controlled inverse kinematics.

The hand points straight down for both primitives. The fingers close along the hand's
y axis, which with a downward hand at euler (pi, 0, theta) points at world angle
theta - pi/2; `hand_orientation(yaw)` turns a closing-direction yaw into that theta.

The hand is symmetric under a half turn about its axis (two equal fingers), so a closing yaw and
the same yaw + pi are one grasp (and one push). The wrist (joint 7, +-2.90 rad) reaches only about
half of all hand yaws near the table; outside it the IK trades position for orientation, measured
here at 20-150 mm off at 3-6 of the 16 rotations. `reachable_closing_yaw` picks the equivalent yaw
the arm reaches best.
"""

from __future__ import annotations

import math

from pathlib import Path

import numpy as np
import pybullet as p
import pybullet_data

from .urdf_copies import invisible_urdf

PANDA_URDF = "franka_panda/panda.urdf"
ARM_JOINTS = (0, 1, 2, 3, 4, 5, 6)
FINGER_JOINTS = (9, 10)
FINGER_LINKS = FINGER_JOINTS  # each finger joint moves the link of the same index
HAND_LINKS = (8, 9, 10)  # panda_hand and the two fingers
TOOL_LINK = 11  # panda_grasptarget: between the fingertips
# A folded pose with the hand high and back, out of the camera's view of the workspace.
HOME_JOINTS = (0.0, -1.2, 0.0, -2.8, 0.0, 1.7, math.pi / 4)
# Rest pose for the IK null space: elbow up, hand down, so solutions stay in one branch.
REST_JOINTS = (0.0, -0.3, 0.0, -2.2, 0.0, 2.0, math.pi / 4)
FINGER_OPEN = 0.04  # metres per finger (8 cm opening)
ARM_FORCE = 240.0
FINGER_FORCE = 60.0
IK_EVERY = 4  # physics steps between IK solutions along a Cartesian path
# A guarded move that stops backs off this far (m): about one IK chunk of a descent (5 mm), the depth
# the fingertips sink into a surface before the stop is seen.
STOP_BACK_OFF = 0.005
# A close `until_still` ends once both fingers move slower than this (m/s), checked every IK_EVERY steps after at least
# FINGER_MIN_CLOSE_STEPS: a finger on an object stops within about 16 steps, an empty close at 0.01 m/s is
# 0.5 mm from shut.
FINGER_STILL_SPEED = 0.01
FINGER_MIN_CLOSE_STEPS = 16


def hand_orientation(closing_yaw: float) -> tuple[float, float, float, float]:
    """Quaternion of a downward hand whose fingers close along world angle `closing_yaw`."""
    return p.getQuaternionFromEuler((math.pi, 0.0, closing_yaw + math.pi / 2))


class PandaArm:
    def __init__(self, client: int, visual: bool = True, ik_iterations: int = 50, ik_stride: int = 1,
                 move_ik_iterations: int = 50):
        """`visual` False: the same arm with nothing to render (see grasp_sim_node.backdrop); `ik_iterations`:
        PyBullet's maxNumIterations per IK solution of a pose reached from afar (teleport, reach checks);
        `move_ik_iterations`: the same for the solutions along a Cartesian move, each from the arm's state a few
        millimetres away; `ik_stride`: a Cartesian move solves the IK every this many chunks of IK_EVERY steps
        and steps the joint targets in between along the straight joint-space line."""
        self.client = client
        self.ik_iterations = ik_iterations
        self.move_ik_iterations = move_ik_iterations
        self.ik_stride = ik_stride
        urdf = PANDA_URDF
        if not visual:
            urdf = invisible_urdf(PANDA_URDF)
        self.body = p.loadURDF(urdf, (0.0, 0.0, 0.0), useFixedBase=True, physicsClientId=client)
        joint_count = p.getNumJoints(self.body, physicsClientId=client)
        self.joint_names = []
        self.movable_joints = []
        limits_low, limits_high = [], []
        for joint in range(joint_count):
            info = p.getJointInfo(self.body, joint, physicsClientId=client)
            if info[2] != p.JOINT_FIXED:
                self.movable_joints.append(joint)
                self.joint_names.append(info[1].decode())
            if joint in ARM_JOINTS:
                limits_low.append(info[8])
                limits_high.append(info[9])
        self._ik_low = limits_low + [0.0, 0.0]
        self._ik_high = limits_high + [FINGER_OPEN, FINGER_OPEN]
        self._ik_range = [h - lo for lo, h in zip(self._ik_low, self._ik_high)]
        self._ik_rest = list(REST_JOINTS) + [FINGER_OPEN, FINGER_OPEN]
        self.go_home()

    # --- state -------------------------------------------------------------------------
    def go_home(self) -> None:
        """Teleport to the home pose, fingers open (used between primitives and on reset)."""
        for joint, angle in zip(ARM_JOINTS, HOME_JOINTS):
            p.resetJointState(self.body, joint, angle, physicsClientId=self.client)
        for joint in FINGER_JOINTS:
            p.resetJointState(self.body, joint, FINGER_OPEN, physicsClientId=self.client)
        self._hold(HOME_JOINTS, FINGER_OPEN)

    def joint_states(self) -> tuple[list[str], list[float], list[float], list[float]]:
        states = p.getJointStates(self.body, self.movable_joints, physicsClientId=self.client)
        return (
            list(self.joint_names),
            [s[0] for s in states],
            [s[1] for s in states],
            [s[3] for s in states],
        )

    @property
    def urdf_path(self) -> Path:
        return Path(pybullet_data.getDataPath()) / PANDA_URDF

    def link_poses(self) -> dict[str, tuple[tuple[float, ...], tuple[float, ...]]]:
        """World pose (position, quaternion x y z w) of every link's URDF frame, the base's included."""
        client = self.client
        base_name = p.getBodyInfo(self.body, physicsClientId=client)[0].decode()
        # PyBullet poses a base by its centre of mass; its URDF frame sits at the inverse inertial offset.
        com_position, com_orientation = p.getBasePositionAndOrientation(self.body, physicsClientId=client)
        inertial_position, inertial_orientation = p.getDynamicsInfo(self.body, -1, physicsClientId=client)[3:5]
        inverse_position, inverse_orientation = p.invertTransform(inertial_position, inertial_orientation)
        poses = {base_name: p.multiplyTransforms(com_position, com_orientation, inverse_position,
                                                 inverse_orientation)}
        for joint in range(p.getNumJoints(self.body, physicsClientId=client)):
            name = p.getJointInfo(self.body, joint, physicsClientId=client)[12].decode()
            state = p.getLinkState(self.body, joint, computeForwardKinematics=True, physicsClientId=client)
            poses[name] = (state[4], state[5])
        return poses

    def tool_pose(self) -> tuple[np.ndarray, np.ndarray]:
        state = p.getLinkState(self.body, TOOL_LINK, computeForwardKinematics=True, physicsClientId=self.client)
        return np.array(state[4]), np.array(state[5])

    def finger_opening(self) -> float:
        """Distance between the fingers in metres."""
        return sum(p.getJointState(self.body, j, physicsClientId=self.client)[0] for j in FINGER_JOINTS)

    def pinching(self, body: int) -> tuple[bool, bool]:
        """For each finger, whether `body` presses on its pad (after the last physics step): a contact
        whose normal is nearer horizontal than vertical, so a finger that only rests on the object's
        top does not count."""
        return tuple(any(abs(c[7][2]) < math.cos(math.pi / 4)
                         for c in p.getContactPoints(self.body, body, link, -1, physicsClientId=self.client))
                     for link in FINGER_LINKS)

    # --- motion ------------------------------------------------------------------------
    def solve_ik(self, position, orientation, iterations: int | None = None) -> list[float]:
        """Joint angles for the tool at this pose, from the arm's current state (`iterations`: default
        ik_iterations)."""
        solution = p.calculateInverseKinematics(
            self.body, TOOL_LINK, position, orientation,
            lowerLimits=self._ik_low, upperLimits=self._ik_high, jointRanges=self._ik_range,
            restPoses=self._ik_rest, maxNumIterations=iterations or self.ik_iterations, residualThreshold=1e-4,
            physicsClientId=self.client,
        )
        return list(solution[: len(ARM_JOINTS)])

    def _ik_pose(self, position, orientation) -> list[float]:
        """Joint angles of the IK solution teleport_to would use (a few rounds from the current state)."""
        for _ in range(3):  # IK from the current state converges in a few rounds
            joints = self.solve_ik(position, orientation)
            for joint, angle in zip(ARM_JOINTS, joints):
                p.resetJointState(self.body, joint, angle, physicsClientId=self.client)
        return joints

    def reach_error(self, position, closing_yaw: float) -> float:
        """Distance (m) between `position` and where the IK puts the tool for this hand pose; the arm is
        left as it was."""
        saved = [s[0] for s in p.getJointStates(self.body, ARM_JOINTS, physicsClientId=self.client)]
        self._ik_pose(position, hand_orientation(closing_yaw))
        error = float(np.linalg.norm(self.tool_pose()[0] - np.asarray(position, dtype=float)))
        for joint, angle in zip(ARM_JOINTS, saved):
            p.resetJointState(self.body, joint, angle, physicsClientId=self.client)
        return error

    def reachable_closing_yaw(self, position, closing_yaw: float) -> float:
        """closing_yaw or closing_yaw + pi (the same parallel-jaw pose): the one the arm reaches best."""
        flipped = math.remainder(closing_yaw + math.pi, 2 * math.pi)
        if self.reach_error(position, flipped) + 1e-4 < self.reach_error(position, closing_yaw):
            return flipped
        return closing_yaw

    def teleport_to(self, position, orientation) -> None:
        """Place the arm at an IK solution instantly (the collision-free approach above the table)."""
        self._hold(self._ik_pose(position, orientation), self._finger_target)

    def move_to(self, position, orientation, steps: int, step_fn, stop_when=None, ik_stride: int | None = None) -> bool:
        """Follow a straight Cartesian line to `position` over `steps` physics steps; with `stop_when`,
        a guarded move: it stops where the tool is once `stop_when()` is true. True if it got there.
        `ik_stride`: this move's own (default: the arm's)."""
        start, _ = self.tool_pose()
        position = np.asarray(position, dtype=float)
        chunks = max(1, steps // IK_EVERY)
        stride = ik_stride or self.ik_stride
        solved_at, solved = 0, np.asarray(self._arm_target, dtype=float)  # the last IK waypoint and its joints
        for i in range(1, chunks + 1):
            if i > solved_at:
                previous_at, previous = solved_at, solved
                solved_at = min(solved_at + stride, chunks)
                solved = np.asarray(self.solve_ik(start + (position - start) * (solved_at / chunks), orientation,
                                                  self.move_ik_iterations))
            if i == solved_at:
                joints = solved
            else:
                joints = previous + (solved - previous) * ((i - previous_at) / (solved_at - previous_at))
            self._hold(joints, self._finger_target)
            step_fn(IK_EVERY)
            if stop_when is not None and stop_when():
                # back off to where the touch began: held where it was pushed to, the hand kept
                # pressing at full force with the fingertips sunk into what they stood on
                self._hold(self.solve_ik(self.tool_pose()[0] + (0.0, 0.0, STOP_BACK_OFF), orientation,
                                         self.move_ik_iterations), self._finger_target)
                step_fn(IK_EVERY)
                return False
        return True

    def resting_on_something(self) -> bool:
        """Whether the hand or a finger is pushed up by something under it (its contact normal within
        45 deg of vertical): a descent that goes on from there presses the fingers into that thing."""
        for contact in p.getContactPoints(bodyA=self.body, physicsClientId=self.client):
            if contact[3] in HAND_LINKS and contact[7][2] > math.cos(math.pi / 4):
                return True
        return False

    def touches_any(self, bodies) -> bool:
        """Whether any link of the arm is in contact with one of `bodies`."""
        wanted = set(bodies)
        return any(contact[2] in wanted
                   for contact in p.getContactPoints(bodyA=self.body, physicsClientId=self.client))

    def set_fingers(self, opening_per_finger: float, steps: int, step_fn, until_still: bool = False) -> int:
        """Drive the fingers to `opening_per_finger` for `steps` physics steps, or with `until_still` until both
        have stopped (at least FINGER_MIN_CLOSE_STEPS, at most `steps`). Returns the steps taken."""
        self._finger_target = opening_per_finger
        p.setJointMotorControlArray(
            self.body, FINGER_JOINTS, p.POSITION_CONTROL,
            targetPositions=[opening_per_finger] * 2, forces=[FINGER_FORCE] * 2,
            physicsClientId=self.client,
        )
        if not until_still:
            step_fn(steps)
            return steps
        taken = 0
        while taken < steps:
            step_fn(IK_EVERY)
            taken += IK_EVERY
            if taken >= FINGER_MIN_CLOSE_STEPS and self.fingers_still():
                break
        return taken

    def fingers_still(self) -> bool:
        states = p.getJointStates(self.body, FINGER_JOINTS, physicsClientId=self.client)
        return all(abs(state[1]) < FINGER_STILL_SPEED for state in states)

    _finger_target = FINGER_OPEN
    _arm_target = HOME_JOINTS

    def _hold(self, arm_joints, finger_target: float) -> None:
        self._arm_target = tuple(arm_joints)
        p.setJointMotorControlArray(
            self.body, ARM_JOINTS, p.POSITION_CONTROL, targetPositions=list(arm_joints),
            forces=[ARM_FORCE] * len(ARM_JOINTS), physicsClientId=self.client,
        )
        p.setJointMotorControlArray(
            self.body, FINGER_JOINTS, p.POSITION_CONTROL, targetPositions=[finger_target] * 2,
            forces=[FINGER_FORCE] * 2, physicsClientId=self.client,
        )
