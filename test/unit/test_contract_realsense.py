"""cell_contract's RealSense conventions: 16UC1 millimetres and the remaps onto realsense-ros' topics."""

import numpy as np

from cell_contract import names
from cell_contract.images import depth_to_metres, depth_to_millimetres, image_to_numpy, numpy_to_image


def test_metres_become_millimetres_rounded_with_zero_for_no_return():
    depth = np.array([[0.7, 0.70049, 0.70051, np.nan], [np.inf, -0.1, 0.0, 65.5354], [65.5356, 0.0004, 0.0006, 1.0]],
                     dtype=np.float32)
    millimetres = depth_to_millimetres(depth)
    assert millimetres.dtype == np.uint16
    assert millimetres.tolist() == [[700, 700, 701, 0], [0, 0, 0, 65535], [0, 0, 1, 1000]]


def test_16uc1_round_trips_through_an_image_within_half_a_millimetre():
    depth = np.random.default_rng(0).uniform(0.3, 2.0, size=(48, 64)).astype(np.float32)
    depth[5, 7] = np.nan
    msg = numpy_to_image(depth_to_millimetres(depth), "16UC1")
    back = depth_to_metres(image_to_numpy(msg), "16UC1")
    assert np.isnan(back[5, 7])
    assert np.nanmax(np.abs(back - depth)) <= 0.0005 + 1e-6


def test_realsense_remaps_point_the_heightmap_nodes_camera_at_realsense_ros_topics():
    assert names.camera_remaps("realsense") == [
        "-r", "camera/color/image_raw:=camera/camera/color/image_raw",
        "-r", "camera/depth/image_raw:=camera/camera/aligned_depth_to_color/image_raw",
        "-r", "camera/color/camera_info:=camera/camera/color/camera_info",
    ]
    assert names.camera_remaps("cell") == []
