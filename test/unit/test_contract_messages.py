"""cell_contract.messages and cell_contract.pairing: the grid as MapMetaData both ways, PoseStamped from
a pose, and colour/depth pairing by stamp."""

import math
from dataclasses import astuple

import pytest

from cell_contract.geometry import quaternion_to_yaw
from cell_contract.grid import HeightmapGrid, Workspace
from cell_contract.messages import MIN_HEIGHT_SPAN_M, grid_from_metadata, grid_to_metadata, pose_stamped
from cell_contract.pairing import StampPairer


def test_grid_survives_metadata_and_back_with_the_readers_z_max():
    grid = HeightmapGrid(Workspace(0.3, 0.5, -0.1, 0.1, -0.002, 0.25), 0.004)
    msg = grid_to_metadata(grid)
    assert (msg.width, msg.height, msg.origin.orientation.w) == (50, 50, 1.0)
    assert grid_from_metadata(msg, z_max=0.25) == grid
    assert grid_from_metadata(msg).workspace.z_max == Workspace().z_max
    msg.origin.position.z = 1.0  # above the reader's top: the box is raised just above z_min
    assert grid_from_metadata(msg).workspace.z_max == pytest.approx(1.0 + MIN_HEIGHT_SPAN_M)


def test_a_non_square_grid_has_columns_along_x_and_rows_along_y_in_metadata():
    # 0.2 m of x and 0.12 m of y at 4 mm: 50 columns (MapMetaData width) by 30 rows (height); a square grid, as
    # every default one is, cannot tell the two apart
    grid = HeightmapGrid(Workspace(0.3, 0.5, -0.1, 0.02, -0.002, 0.25), 0.004)
    assert (grid.width, grid.height, grid.shape) == (50, 30, (30, 50))
    assert grid.cell_center(29, 49) == pytest.approx((0.3 + 49.5 * 0.004, -0.1 + 29.5 * 0.004))
    msg = grid_to_metadata(grid)
    assert (msg.width, msg.height) == (50, 30)
    assert (msg.origin.position.x, msg.origin.position.y, msg.origin.position.z) == (0.3, -0.1, -0.002)
    msg.width, msg.height = 40, 25  # a grid described by another node: x spans width, y spans height
    back = grid_from_metadata(msg, z_max=0.25).workspace
    assert (back.x_max, back.y_max) == pytest.approx((0.3 + 40 * 0.004, -0.1 + 25 * 0.004))
    back = grid_from_metadata(grid_to_metadata(grid), z_max=0.25)
    assert back.shape == (30, 50) and back.resolution == 0.004
    assert astuple(back.workspace) == pytest.approx(astuple(grid.workspace))  # -0.1 + 30 * 0.004 is 0.02 - 1e-17


def test_unusable_metadata_raises_value_error():
    msg = grid_to_metadata(HeightmapGrid())
    msg.resolution = 0.0
    with pytest.raises(ValueError):
        grid_from_metadata(msg)


def test_pose_stamped_from_yaw_or_quaternion():
    msg = pose_stamped(0.4, -0.1, 0.02, 0.7)
    assert msg.header.frame_id == "world" and (msg.pose.position.x, msg.pose.position.z) == (0.4, 0.02)
    o = msg.pose.orientation
    assert quaternion_to_yaw(o.x, o.y, o.z, o.w) == pytest.approx(0.7)
    q = (0.0, math.sqrt(0.5), 0.0, math.sqrt(0.5))
    o = pose_stamped(1.0, 2.0, 3.0, quaternion=q, frame_id="camera").pose.orientation
    assert (o.x, o.y, o.z, o.w) == q


def test_pairs_by_exact_stamp_and_retires_older_images():
    dropped = []
    pairer = StampPairer(2, on_unpaired=dropped.append)
    assert pairer.offer("color", 1, "c1") is None
    assert pairer.offer("color", 2, "c2") is None
    assert pairer.offer("depth", 2, "d2") == ("c2", "d2")  # colour first, whichever came first
    assert dropped == [1] and len(pairer) == 0
    for stamp in (3, 4, 5):
        pairer.offer("depth", stamp, f"d{stamp}")
    assert dropped == [1, 3] and len(pairer) == 2  # bounded: the oldest goes
    assert pairer.offer("color", 5, "c5") == ("c5", "d5") and dropped == [1, 3, 4]


def test_a_full_queue_drops_the_first_received_not_the_lowest_stamp():
    dropped = []
    pairer = StampPairer(2, on_unpaired=dropped.append)
    pairer.offer("color", 10**18, "junk")  # a far-future stamp
    pairer.offer("color", 7, "c7")
    pairer.offer("color", 8, "c8")
    assert dropped == [10**18]
    assert pairer.offer("depth", 8, "d8") == ("c8", "d8")
