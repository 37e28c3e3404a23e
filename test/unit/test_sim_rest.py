"""Objects at rest asleep, the close that ends when the fingers stop, and outcomes kept: real PyBullet, no ROS."""

import math

import numpy as np
import pybullet as p
import pytest

from grasp_sim_node.arm import FINGER_MIN_CLOSE_STEPS, FINGER_OPEN, hand_orientation
from grasp_sim_node.cell import FULLY_CLOSED_OPENING, CellConfig, GraspCell
from grasp_sim_node.rest import at_rest

def _cell(**changes) -> GraspCell:
    return GraspCell(CellConfig(seed=5, num_objects=1, **changes))


QUIET_STEPS = 600  # 2.5 s of simulated time: past Bullet's 2 s below the sleep threshold


def _shift_under_force(cell: GraspCell) -> float:
    """How far the settled object moves in 0.1 s of a 2 N push applied to it directly (no contact)."""
    obj = cell.objects[0]
    before = cell.object_pose(obj)[0]
    for _ in range(24):
        p.applyExternalForce(obj.body, -1, (2.0, 0.0, 0.0), (0, 0, 0), p.WORLD_FRAME, physicsClientId=cell.client)
        cell.step(1)
    return float(np.linalg.norm(cell.object_pose(obj)[0] - before))


def test_objects_still_for_two_seconds_sleep_only_with_sleeping():
    asleep, awake = _cell(sleeping=True), _cell(sleeping=False)
    try:
        for cell in (asleep, awake):
            cell.step(QUIET_STEPS)
            assert at_rest(cell.client, [o.body for o in cell.objects])
        # a sleeping body is not integrated: a force alone does not move it, only a touch wakes it
        assert _shift_under_force(asleep) == 0.0
        assert _shift_under_force(awake) > 0.01
    finally:
        asleep.close()
        awake.close()


def test_the_arm_wakes_a_sleeping_object_and_moves_it():
    moved = {}
    for sleeping in (True, False):
        cell = _cell(sleeping=sleeping)
        try:
            cell.step(QUIET_STEPS)
            obj = cell.objects[0]
            (x, y, _), _ = cell.object_pose(obj)
            outcome = cell.push(x - 0.05, y, 0.02, 0.0)
            moved[sleeping] = outcome.success, cell.object_pose(obj)[0][0] - x
        finally:
            cell.close()
    assert moved[True][0] and moved[False][0]
    assert moved[True][1] > 0.02 and moved[False][1] > 0.02


def test_a_slowly_sliding_object_is_not_put_to_sleep():
    """Bullet's own threshold (about 0.2 m/s) would stop an object sliding at 5 cm/s; ours is at_rest's speed."""
    cell = _cell(sleeping=True)
    try:
        body = cell.objects[0].body
        p.setGravity(0, 0, 0, physicsClientId=cell.client)
        p.resetBasePositionAndOrientation(body, (0.4, 0.0, 0.3), (0, 0, 0, 1), physicsClientId=cell.client)
        p.resetBaseVelocity(body, (0.05, 0.0, 0.0), (0, 0, 0), physicsClientId=cell.client)
        cell.step(QUIET_STEPS)
        assert p.getBaseVelocity(body, physicsClientId=cell.client)[0][0] > 0.03
    finally:
        cell.close()


def test_at_rest_sees_a_falling_object():
    cell = _cell(sleeping=True)
    try:
        body = cell.objects[0].body
        p.resetBasePositionAndOrientation(body, (0.5, 0.0, 0.2), (0, 0, 0, 1), physicsClientId=cell.client)
        cell.step(12)
        assert not at_rest(cell.client, [body])
        cell.settle()
        assert at_rest(cell.client, [body])
    finally:
        cell.close()


@pytest.mark.parametrize("closing_on", ["nothing", "an object"])
def test_close_until_still_ends_early_and_where_the_full_close_ends(closing_on):
    """The grasp check reads the opening: an empty close must still end fully closed, a held object between
    the pads as after the full 72 steps."""
    openings, steps = {}, {}
    for until_still in (True, False):
        cell = _cell(close_until_still=until_still)
        try:
            arm = cell.arm
            (x, y, z), _ = cell.object_pose(cell.objects[0])
            if closing_on == "nothing":
                x += 0.15
            grasp_z = max(z - 0.01, 0.005)
            orientation = hand_orientation(0.0)
            arm.set_fingers(FINGER_OPEN, 0, cell.step)
            arm.teleport_to((x, y, grasp_z + 0.12), orientation)
            arm.move_to((x, y, grasp_z), orientation, 96, cell.step, stop_when=arm.resting_on_something)
            steps[until_still] = arm.set_fingers(0.0, 72, cell.step, until_still=until_still)
            openings[until_still] = arm.finger_opening()
        finally:
            cell.close()
    assert steps[False] == 72
    assert FINGER_MIN_CLOSE_STEPS <= steps[True] < 72
    if closing_on == "nothing":
        assert openings[True] < FULLY_CLOSED_OPENING and openings[False] < FULLY_CLOSED_OPENING
    else:
        assert openings[True] > FULLY_CLOSED_OPENING
        assert openings[True] == pytest.approx(openings[False], abs=0.003)


def _outcomes(config: CellConfig, actions: int = 8) -> list[tuple]:
    """outcome_study's scripted policy on one seed: what each action reports."""
    cell = GraspCell(config)
    policy = np.random.default_rng(10_000 + config.seed)
    seen = []
    try:
        for k in range(actions):
            target = cell.objects[int(policy.integers(len(cell.objects)))]
            (x, y, z), _ = cell.object_pose(target)
            yaw = float(policy.uniform(-math.pi, math.pi))
            if k % 4 == 3:
                outcome = cell.push(x - 0.05 * math.cos(yaw), y - 0.05 * math.sin(yaw), 0.02, yaw)
            else:
                outcome = cell.grasp(x, y, z + target.scale[2] / 2, yaw)
            seen.append((outcome.primitive, outcome.success, outcome.object_id, outcome.objects_remaining,
                         round(outcome.x, 6), round(outcome.y, 6)))
    finally:
        cell.close()
    return seen


def test_the_adopted_physics_is_deterministic():
    """One seed and one command sequence give one sequence of outcomes with sleeping objects, the close that
    ends when the fingers stop (the defaults results/physics-steps/ adopted), the rest watch and the lift's IK every
    third chunk (results/physics-ik/), and no lift after a close shut on nothing (results/physics-primitives/paired/):
    a sleeping body wakes the same way every run."""
    config = CellConfig(seed=101)
    assert (config.sleeping, config.close_until_still, config.ik_iterations) == (True, True, 50)
    assert (config.sleep_each_at_rest, config.ik_stride, config.lift_ik_stride) == (True, 1, 3)
    assert (config.empty_close_skips_lift, config.push_retreat) == (True, True)
    assert _outcomes(config) == _outcomes(CellConfig(seed=101))


# The outcome sequence of `_outcomes(CellConfig(seed=101))` at commit 568e861, before sleep_each_at_rest, the IK
# strides and the skipped empty lift existed: with them off the cell must still give it.
OUTCOMES_BEFORE_REST_WATCH = [
    ("grasp", True, 7, 7, 0.620513, 0.000349), ("grasp", False, -1, 7, 0.498585, -0.106868),
    ("grasp", True, 1, 6, 0.633581, 0.111219), ("push", False, -1, 6, 0.581789, -0.062363),
    ("grasp", True, 2, 5, 0.639796, -0.048933), ("grasp", True, 6, 4, 0.521003, -0.037147),
    ("grasp", False, -1, 4, 0.522744, -0.037376), ("push", True, 0, 4, 0.44332, -0.117783),
]


def test_the_physics_before_the_rest_watch_and_the_ik_stride_is_reproducible():
    before = CellConfig(seed=101, sleep_each_at_rest=False, ik_stride=1, lift_ik_stride=1, empty_close_skips_lift=False)
    assert _outcomes(before) == OUTCOMES_BEFORE_REST_WATCH


def _woken(cell: GraspCell) -> None:
    """Wake the settled (asleep) object without moving it."""
    p.changeDynamics(cell.objects[0].body, -1, activationState=p.ACTIVATION_STATE_WAKE_UP, physicsClientId=cell.client)


def test_sleep_each_at_rest_puts_a_woken_resting_object_back_to_sleep():
    """Between settles (no settle runs here), only the rest watch puts a woken object at rest back to sleep."""
    watched, unwatched = _cell(sleep_each_at_rest=True), _cell(sleep_each_at_rest=False)
    try:
        for cell in (watched, unwatched):
            cell.step(240)  # at rest by Bullet's measure too (it wakes a body spinning faster than 0.01 rad/s)
            _woken(cell)
            cell.step(12)  # three checks of the watch, far from Bullet's own 2 s
        assert _shift_under_force(watched) == 0.0
        assert _shift_under_force(unwatched) > 0.01
    finally:
        watched.close()
        unwatched.close()


def test_the_arm_still_wakes_and_pushes_an_object_the_rest_watch_put_to_sleep():
    cell = _cell(sleep_each_at_rest=True)
    try:
        obj = cell.objects[0]
        cell.step(240)
        _woken(cell)
        cell.step(12)
        assert _shift_under_force(cell) == 0.0
        (x, y, _), _ = cell.object_pose(obj)
        assert cell.push(x - 0.05, y, 0.02, 0.0).success
        assert cell.object_pose(obj)[0][0] - x > 0.02
    finally:
        cell.close()


def _tool_path(ik_stride: int) -> tuple[list[np.ndarray], int]:
    """The tool's position every 4 steps of a 20 cm lift and a 22 cm traverse in free space, and the IK solutions."""
    cell = _cell(ik_stride=ik_stride)  # every move here takes the arm's stride
    arm, path = cell.arm, []
    solve, solutions = arm.solve_ik, []
    arm.solve_ik = lambda *args: solutions.append(1) or solve(*args)
    try:
        orientation = hand_orientation(0.4)
        arm.teleport_to((0.5, 0.1, 0.15), orientation)
        solutions.clear()
        for goal in ((0.5, 0.1, 0.35), (0.6, -0.1, 0.35)):
            arm.move_to(goal, orientation, 96, lambda n: (cell.step(n), path.append(arm.tool_pose()[0])))
    finally:
        cell.close()
    return path, len(solutions)


def test_an_ik_stride_of_two_solves_half_as_often_on_nearly_the_same_path():
    every_chunk, solutions_every_chunk = _tool_path(1)
    every_second, solutions_every_second = _tool_path(2)
    assert (solutions_every_chunk, solutions_every_second) == (48, 24)
    deviation = [float(np.linalg.norm(a - b)) for a, b in zip(every_chunk, every_second)]
    # the straight lift within 0.5 mm; at the corner the second move starts up to 3 mm off, and ends within 0.5 mm
    assert max(deviation[:24]) < 0.0005 and max(deviation) < 0.003 and deviation[-1] < 0.0005


def _grasp_ik_solutions(**changes) -> tuple[int, bool]:
    """IK solutions of one grasp of the settled single object at its centre, and whether it held it."""
    cell = _cell(**changes)
    solve, solutions = cell.arm.solve_ik, []
    cell.arm.solve_ik = lambda *args: solutions.append(1) or solve(*args)
    try:
        obj = cell.objects[0]
        (x, y, z), _ = cell.object_pose(obj)
        success = cell.grasp(x, y, z + obj.scale[2] / 2, 0.0).success
    finally:
        cell.close()
    return len(solutions), success


def test_a_lift_ik_stride_of_three_solves_the_lift_a_third_as_often_and_still_lifts():
    every_chunk, held = _grasp_ik_solutions(lift_ik_stride=1)
    every_third, still_held = _grasp_ik_solutions(lift_ik_stride=3)
    assert every_chunk - every_third == 24 - 8  # the lift's 24 chunks
    assert held and still_held
