"""heightmap_node/transform_chain.py: chains composed and looked up at a stamp, with known answers."""

import math

import numpy as np
import pytest

from cell_contract.geometry import optical_rotation, quaternion_to_matrix, yaw_to_quaternion
from grasp_sim_node.transforms import camera_transforms
from heightmap_node.transform_chain import (
    MISSING, STALE, RigidTransform, TransformBuffer, TransformError, checked_transform, slerp,
)

S = 10**9  # ns per second
HALF_S = S // 2


def yaw_of(transform: RigidTransform) -> float:
    m = transform.matrix()
    return math.atan2(m[1, 0], m[0, 0])


def moved(x=0.0, y=0.0, z=0.0, yaw=0.0) -> RigidTransform:
    return RigidTransform((x, y, z), yaw_to_quaternion(yaw))


def test_a_three_edge_chain_composes_to_the_known_pose():
    # world -> base: 1 m along x, turned 90 deg; base -> camera_link: 1 m along base y (world -x), so the
    # link sits at the world origin facing +y; camera_link -> optical: the ROS body-to-optical turn.
    buffer = TransformBuffer()
    buffer.add("world", "base", 0, moved(x=1.0, yaw=math.pi / 2), static=True)
    buffer.add("base", "camera_link", 0, moved(y=1.0, z=0.5), static=True)
    buffer.add("camera_link", "optical", 0, RigidTransform((0.0, 0.0, 0.0), (-0.5, 0.5, -0.5, 0.5)), static=True)
    link = buffer.lookup("world", "camera_link", 7 * S, 0)
    np.testing.assert_allclose(link.translation, (0.0, 0.0, 0.5), atol=1e-12)
    assert yaw_of(link) == pytest.approx(math.pi / 2)
    optical = buffer.lookup("world", "optical", 7 * S, 0).matrix()
    # Optical z (forward) = the link's x = world +y; optical x (right) = the link's -y = world +x; y down.
    np.testing.assert_allclose(optical[:, 2], (0.0, 1.0, 0.0), atol=1e-12)
    np.testing.assert_allclose(optical[:, 0], (1.0, 0.0, 0.0), atol=1e-12)
    np.testing.assert_allclose(optical[:, 1], (0.0, 0.0, -1.0), atol=1e-12)


def test_the_sims_camera_frames_compose_to_its_camera_pose():
    eye, target = (0.5, -0.3, 0.7), (0.5, 0.0, 0.0)
    rotation = optical_rotation(eye, target, (0.0, 0.0, 1.0))
    buffer = TransformBuffer()
    for edge in camera_transforms(eye, rotation):
        buffer.add(edge.parent, edge.child, 0, checked_transform(edge.translation, edge.rotation), static=True)
    pose = buffer.lookup("world", "camera_color_optical_frame", 3 * S, 0)
    np.testing.assert_allclose(pose.translation, eye, atol=1e-12)
    np.testing.assert_allclose(pose.matrix(), rotation, atol=1e-12)


def test_lookup_between_two_branches_goes_through_the_common_ancestor():
    # map is the root; world and the camera hang on it. The camera in world = inverse(world in map) * camera.
    buffer = TransformBuffer()
    buffer.add("map", "world", 0, moved(x=2.0, yaw=math.pi), static=True)
    buffer.add("map", "camera", 0, moved(x=1.0, y=1.0), static=True)
    pose = buffer.lookup("world", "camera", 0, 0)
    np.testing.assert_allclose(pose.translation, (1.0, -1.0, 0.0), atol=1e-12)  # 1 m behind, 1 m right of world
    assert abs(yaw_of(pose)) == pytest.approx(math.pi)
    back = buffer.lookup("camera", "world", 0, 0)
    np.testing.assert_allclose(back.then(pose).translation, (0.0, 0.0, 0.0), atol=1e-12)


def test_a_moving_edge_is_interpolated_between_the_samples_around_the_stamp():
    buffer = TransformBuffer()
    buffer.add("world", "tool", 0, moved(x=0.0, yaw=0.0), static=False)
    buffer.add("world", "tool", S, moved(x=1.0, yaw=math.pi / 2), static=False)
    quarter = buffer.lookup("world", "tool", S // 4, max_age_ns=S)
    np.testing.assert_allclose(quarter.translation, (0.25, 0.0, 0.0), atol=1e-12)
    assert yaw_of(quarter) == pytest.approx(math.pi / 8)
    exact = buffer.lookup("world", "tool", S, max_age_ns=0)
    assert exact.translation == pytest.approx((1.0, 0.0, 0.0))


def test_after_the_last_sample_the_latest_one_holds_for_max_age_then_the_chain_is_stale():
    buffer = TransformBuffer()
    buffer.add("world", "base", 0, moved(z=1.0), static=True)
    buffer.add("base", "tool", S, moved(x=0.3), static=False)
    held = buffer.lookup("world", "tool", S + HALF_S, max_age_ns=HALF_S)
    assert held.translation == pytest.approx((0.3, 0.0, 1.0))  # latest-before, not extrapolated
    with pytest.raises(TransformError, match=r"'base' -> 'tool' is stale: its latest sample at or before.*0\.600 s from it") as stale:
        buffer.lookup("world", "tool", S + 6 * S // 10, max_age_ns=HALF_S)
    assert stale.value.kind == STALE
    buffer.add("base", "tool", 2 * S, moved(x=0.5), static=False)  # a newer sample makes it current again
    assert buffer.lookup("world", "tool", S + 6 * S // 10, max_age_ns=HALF_S).translation == pytest.approx((0.42, 0.0, 1.0))
    with pytest.raises(TransformError, match="nearest sample to the frame"):
        buffer.lookup("world", "tool", S + HALF_S, max_age_ns=S // 10)


def test_a_long_gap_between_samples_is_stale_even_with_a_later_sample():
    buffer = TransformBuffer()
    buffer.add("world", "tool", 0, moved(x=0.0), static=False)
    buffer.add("world", "tool", 4 * S, moved(x=4.0), static=False)
    with pytest.raises(TransformError, match="stale"):
        buffer.lookup("world", "tool", 2 * S, max_age_ns=HALF_S)


def test_a_stamp_before_the_first_sample_kept_is_missing():
    buffer = TransformBuffer()
    buffer.add("world", "tool", 5 * S, moved(), static=False)
    with pytest.raises(TransformError, match=r"not known at 4\.000 s: the earliest kept is 5\.000 s") as early:
        buffer.lookup("world", "tool", 4 * S, max_age_ns=S)
    assert early.value.kind == MISSING


def test_static_edges_hold_at_any_stamp():
    buffer = TransformBuffer()
    buffer.add("world", "camera", 50 * S, moved(z=0.7), static=True)
    for stamp in (0, 50 * S, 10**6 * S):
        assert buffer.lookup("world", "camera", stamp, max_age_ns=0).translation == (0.0, 0.0, 0.7)


def test_missing_frames_and_broken_chains_say_which_frame():
    buffer = TransformBuffer()
    with pytest.raises(TransformError, match="'camera' is not in the transforms"):
        buffer.lookup("world", "camera", 0, S)
    buffer.add("camera_link", "camera", 0, moved(), static=True)
    buffer.add("world", "base", 0, moved(), static=True)
    with pytest.raises(TransformError, match="not connected: their chains end at 'camera_link' and 'world'") as broken:
        buffer.lookup("world", "camera", 0, S)
    assert broken.value.kind == MISSING
    buffer.add("base", "camera_link", 0, moved(), static=True)  # the missing link arrives
    buffer.lookup("world", "camera", 0, S)


def test_a_loop_is_an_error_not_a_hang():
    buffer = TransformBuffer()
    buffer.add("a", "b", 0, moved(), static=True)
    buffer.add("b", "c", 0, moved(), static=True)
    buffer.add("c", "a", 0, moved(), static=True)
    with pytest.raises(TransformError, match="loop"):
        buffer.lookup("a", "c", 0, 0)


def test_a_new_parent_starts_the_frames_history_afresh():
    buffer = TransformBuffer()
    buffer.add("world", "camera", 0, moved(x=1.0), static=False)
    buffer.add("world", "base", 0, moved(y=2.0), static=True)
    buffer.add("base", "camera", S, moved(x=0.5), static=False)
    assert buffer.lookup("world", "camera", S, 0).translation == pytest.approx((0.5, 2.0, 0.0))
    with pytest.raises(TransformError, match="not known at 0.000 s"):
        buffer.lookup("world", "camera", 0, S)  # the sample under the old parent is gone


def test_history_is_bounded_by_time_and_by_count():
    buffer = TransformBuffer(history_ns=2 * S, max_samples=5)
    for k in range(20):
        buffer.add("world", "tool", k * S // 10, moved(x=k), static=False)
    with pytest.raises(TransformError, match="earliest kept is 1.500 s"):
        buffer.lookup("world", "tool", S, S)
    buffer = TransformBuffer(history_ns=100 * S)
    for k in range(1500):
        buffer.add("world", "tool", k, moved(x=k), static=False)
    with pytest.raises(TransformError, match="not known"):
        buffer.lookup("world", "tool", 499, 0)
    assert buffer.lookup("world", "tool", 500, 0).translation[0] == 500.0


def test_a_clock_that_goes_back_restarts_the_frames_history():
    buffer = TransformBuffer(history_ns=10 * S)
    for k in range(5):
        buffer.add("world", "tool", (500 + k) * S, moved(x=1.0), static=False)
    buffer.add("world", "tool", 2 * S, moved(x=2.0), static=False)  # a restarted publisher, sim time from 0
    assert buffer.lookup("world", "tool", 2 * S, 0).translation == (2.0, 0.0, 0.0)
    with pytest.raises(TransformError, match="stale"):
        buffer.lookup("world", "tool", 504 * S, S)  # the old clock's samples are gone


def test_out_of_order_samples_are_sorted_and_a_repeated_stamp_replaced():
    buffer = TransformBuffer()
    buffer.add("world", "tool", 2 * S, moved(x=2.0), static=False)
    buffer.add("world", "tool", 0, moved(x=0.0), static=False)
    buffer.add("world", "tool", 2 * S, moved(x=4.0), static=False)
    assert buffer.lookup("world", "tool", S, S).translation == pytest.approx((2.0, 0.0, 0.0))


@pytest.mark.parametrize("translation, rotation, reason", [
    ((0.0, math.nan, 0.0), (0.0, 0.0, 0.0, 1.0), "not finite"),
    ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), "norm"),
    ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 2.0), "norm"),
    ((0.0, 0.0, 0.0), (math.inf, 0.0, 0.0, 1.0), "non-finite"),
])
def test_unusable_transform_values_are_refused(translation, rotation, reason):
    with pytest.raises(ValueError, match=reason):
        checked_transform(translation, rotation)


def test_frame_names_that_make_no_edge_are_refused():
    buffer = TransformBuffer()
    for parent, child in (("", "a"), ("a", ""), ("a", "a")):
        with pytest.raises(ValueError):
            buffer.add(parent, child, 0, moved(), static=True)
    assert buffer.frames() == set()


def test_slerp_takes_the_short_arc_and_keeps_unit_length():
    a, b = yaw_to_quaternion(0.0), tuple(-v for v in yaw_to_quaternion(math.pi / 2))  # -q: the same rotation
    half = slerp(a, b, 0.5)
    assert np.linalg.norm(half) == pytest.approx(1.0)
    np.testing.assert_allclose(quaternion_to_matrix(*half), quaternion_to_matrix(*yaw_to_quaternion(math.pi / 4)), atol=1e-12)
