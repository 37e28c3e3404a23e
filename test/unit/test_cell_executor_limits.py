"""cell_executor's safety limits and back-off, free of ROS: which candidates a cell may execute and why not."""

import math

import pytest

from cell_contract.geometry import yaw_to_quaternion
from cell_contract.grid import Workspace
from cell_executor.limits import Backoff, Pose, SafetyLimits, first_allowed, refusal

LIMITS = SafetyLimits(Workspace(x_min=0.3, x_max=0.7, y_min=-0.2, y_max=0.2, z_min=0.0, z_max=0.4), max_height=0.1,
                      primitives=("grasp",))


def grasp(x=0.5, y=0.0, z=0.03, yaw=0.3, frame="world", primitive="grasp", quaternion=None):
    return Pose(primitive, frame, x, y, z, quaternion or yaw_to_quaternion(yaw))


def test_a_top_down_grasp_inside_the_box_is_allowed():
    assert refusal(grasp(), LIMITS) is None
    assert refusal(grasp(x=0.3, y=-0.2, z=0.0), LIMITS) is None  # the box is half-open: its min corner is in


@pytest.mark.parametrize("pose, reason", [
    (grasp(primitive="push"), "not allowed"),
    (grasp(frame="camera_color_optical_frame"), "frame_id"),
    (grasp(x=math.nan), "not finite"),
    (grasp(quaternion=(0.0, 0.0, 0.0, 2.0)), "norm"),
    (grasp(quaternion=(0.0, math.sin(0.2), 0.0, math.cos(0.2))), "tilted"),
    (grasp(x=0.7), "outside the workspace box"),  # the max bound is out
    (grasp(y=-0.25), "outside the workspace box"),
    (grasp(z=-0.01), "outside the workspace box"),
    (grasp(z=0.2), "above max_height"),
])
def test_a_candidate_outside_the_limits_is_refused_with_its_reason(pose, reason):
    assert reason in refusal(pose, LIMITS)


def test_the_first_candidate_within_the_limits_is_chosen_and_those_before_it_are_skipped():
    poses = [grasp(x=0.1), grasp(z=0.5), grasp(x=0.45), grasp(x=0.55)]
    chosen, skipped = first_allowed(poses, LIMITS)
    assert chosen == 2
    assert [index for index, _ in skipped] == [0, 1]
    assert first_allowed([grasp(primitive="push")], LIMITS)[0] is None


def test_limits_that_make_no_sense_are_refused():
    with pytest.raises(ValueError, match="primitives"):
        SafetyLimits(Workspace(), 0.1, primitives=("lift",))
    with pytest.raises(ValueError, match="primitives"):
        SafetyLimits(Workspace(), 0.1, primitives=())
    with pytest.raises(ValueError, match="finite"):
        SafetyLimits(Workspace(), math.inf)


def test_the_back_off_doubles_to_its_cap_and_starts_again_after_a_success():
    backoff = Backoff(0.5, 3.0)
    assert [backoff.next_delay() for _ in range(5)] == [0.5, 1.0, 2.0, 3.0, 3.0]
    backoff.reset()
    assert backoff.next_delay() == 0.5
    with pytest.raises(ValueError):
        Backoff(2.0, 1.0)
