"""The steps a primitive skips when their outcome is already decided: a lift after a close on nothing, the rise after a
push. Real PyBullet, no ROS; the counts are exact, the outcomes those of the full primitive."""

import math

import numpy as np

from grasp_sim_node.cell import CellConfig, GraspCell

LIFT_STEPS, RETREAT_STEPS = 96, 48


def _cell(**changes) -> GraspCell:
    return GraspCell(CellConfig(seed=5, num_objects=1, **changes))


def _far_from(cell: GraspCell, xy) -> tuple[float, float]:
    """The workspace corner farthest from `xy`, 8 cm inside: table only."""
    ws = cell.config.workspace
    x = ws.x_min + 0.08 if xy[0] > (ws.x_min + ws.x_max) / 2 else ws.x_max - 0.08
    y = ws.y_min + 0.08 if xy[1] > (ws.y_min + ws.y_max) / 2 else ws.y_max - 0.08
    return x, y


def _grasp(where: str, **changes):
    """One grasp (on the table far from the object, or at the object's top centre): its outcome, the physics steps
    it took and the object's position after it."""
    cell = _cell(**changes)
    try:
        obj = cell.objects[0]
        (x, y, z), _ = cell.object_pose(obj)
        if where == "table":
            x, y = _far_from(cell, (x, y))
            z = 0.0
        else:
            z += obj.scale[2] / 2
        before = cell.clock.steps
        outcome = cell.grasp(x, y, z, 0.3)
        steps = cell.clock.steps - before
        position = cell.object_pose(obj)[0] if cell.objects else None
    finally:
        cell.close()
    return outcome, steps, position


def test_a_close_shut_on_nothing_skips_the_lift_and_reports_the_same_outcome():
    lifted, lifted_steps, lifted_position = _grasp("table", empty_close_skips_lift=False)
    skipped, skipped_steps, skipped_position = _grasp("table", empty_close_skips_lift=True)
    assert lifted_steps - skipped_steps == LIFT_STEPS
    for outcome in (lifted, skipped):
        assert outcome.executed and not outcome.success and outcome.objects_removed == 0
        assert outcome.lifted_shapes == "" and outcome.object_id == -1
    assert np.allclose(lifted_position, skipped_position, atol=1e-4)  # the object far away never moved


def test_a_close_on_an_object_still_lifts_it():
    full, full_steps, _ = _grasp("object", empty_close_skips_lift=False)
    watched, watched_steps, _ = _grasp("object", empty_close_skips_lift=True)
    assert full.success and watched.success and watched.objects_removed == 1
    assert watched_steps == full_steps  # the same primitive, lift included, step for step


def _push(**changes):
    cell = _cell(**changes)
    try:
        obj = cell.objects[0]
        (x, y, _), _ = cell.object_pose(obj)
        yaw = 0.7
        before_steps, before = cell.clock.steps, cell.object_pose(obj)[0]
        outcome = cell.push(x - 0.06 * math.cos(yaw), y - 0.06 * math.sin(yaw), 0.02, yaw)
        steps = cell.clock.steps - before_steps
        shift = float(np.linalg.norm((cell.object_pose(obj)[0] - before)[:2]))
    finally:
        cell.close()
    return outcome, steps, shift


def test_without_the_retreat_a_push_moves_the_object_as_far_in_48_fewer_steps():
    rising, rising_steps, rising_shift = _push(push_retreat=True)
    going, going_steps, going_shift = _push(push_retreat=False)
    assert rising.success and going.success
    assert rising_steps - going_steps == RETREAT_STEPS
    # the 10 cm push carried the object 4 cm or more either way, and the rise adds nothing to it
    assert rising_shift > 0.04 and abs(rising_shift - going_shift) < 0.01
