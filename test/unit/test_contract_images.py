"""cell_contract conversions: Image / CameraInfo / PointCloud2 <-> numpy."""

import numpy as np
import pytest
from sensor_msgs.msg import CameraInfo, Image

from cell_contract.images import (
    ImageFormatError, PinholeIntrinsics, camera_info_from_intrinsics, color_to_rgb, depth_to_metres, image_to_numpy,
    intrinsics_from_camera_info, numpy_to_image, pointcloud2_to_xyzrgb, xyzrgb_to_pointcloud2,
)


@pytest.mark.parametrize("encoding, array", [
    ("rgb8", np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)),
    ("bgra8", np.arange(2 * 3 * 4, dtype=np.uint8).reshape(2, 3, 4)),
    ("32FC1", np.array([[0.5, np.nan, 1.25]], dtype=np.float32)),
    ("16UC1", np.array([[0, 700, 65535]], dtype=np.uint16)),
])
def test_round_trip(encoding, array):
    back = image_to_numpy(numpy_to_image(array, encoding))
    np.testing.assert_array_equal(back, array)


def test_row_padding_and_big_endian_are_honoured():
    values = np.array([[1.0, 2.0], [3.0, 4.0]], dtype=">f4")
    rows = [values[r].tobytes() + b"\xff" * 4 for r in range(2)]  # 4 padding bytes per row
    msg = Image(height=2, width=2, encoding="32FC1", is_bigendian=1, step=12, data=b"".join(rows))
    np.testing.assert_array_equal(image_to_numpy(msg), values.astype(np.float32))


@pytest.mark.parametrize("change, message", [
    (dict(encoding="yuv422"), "unknown encoding"),
    (dict(step=2), "step"),
    (dict(data=b"\x00" * 5), "bytes"),
    (dict(width=0), "empty"),
    (dict(width=100000, height=100000), "exceeds"),
])
def test_malformed_images_raise_clear_errors(change, message):
    fields = dict(height=2, width=2, encoding="rgb8", step=6, data=b"\x00" * 12)
    fields.update(change)
    with pytest.raises(ImageFormatError, match=message):
        image_to_numpy(Image(**fields))


def test_colour_and_depth_normalisation():
    bgr = np.array([[[1, 2, 3]]], dtype=np.uint8)
    assert color_to_rgb(bgr, "bgr8").tolist() == [[[3, 2, 1]]]
    metres = depth_to_metres(np.array([[0, 1500]], dtype=np.uint16), "16UC1")
    assert np.isnan(metres[0, 0]) and metres[0, 1] == pytest.approx(1.5)
    metres = depth_to_metres(np.array([[np.inf, -1.0, 0.7]], dtype=np.float32), "32FC1")
    assert np.isnan(metres[0, :2]).all() and metres[0, 2] == pytest.approx(0.7)


def test_camera_info_prefers_p_then_k_and_rejects_zeros():
    intr = PinholeIntrinsics(640, 480, 500.0, 510.0, 319.5, 239.5)
    assert intrinsics_from_camera_info(camera_info_from_intrinsics(intr)) == intr
    only_k = CameraInfo(width=640, height=480, k=[400.0, 0, 320, 0, 400.0, 240, 0, 0, 1])
    assert intrinsics_from_camera_info(only_k).fx == 400.0
    with pytest.raises(ImageFormatError):
        intrinsics_from_camera_info(CameraInfo(width=640, height=480))


def test_pointcloud_round_trip_packs_rgb():
    xyz = np.array([[0.1, -0.2, 0.3], [1.0, 2.0, 3.0]], dtype=np.float32)
    rgb = np.array([[255, 0, 10], [1, 2, 3]], dtype=np.uint8)
    msg = xyzrgb_to_pointcloud2(xyz, rgb, frame_id="world")
    assert msg.point_step == 16 and msg.width == 2 and [f.name for f in msg.fields] == ["x", "y", "z", "rgb"]
    back_xyz, back_rgb = pointcloud2_to_xyzrgb(msg)
    np.testing.assert_array_equal(back_xyz, xyz)
    np.testing.assert_array_equal(back_rgb, rgb)


def test_camera_info_k_and_p_are_laid_out_as_ros_readers_expect():
    # sensor_msgs/CameraInfo, row-major: K = [fx 0 cx; 0 fy cy; 0 0 1], P = [fx 0 cx 0; 0 fy cy 0; 0 0 1 0]. Other
    # readers (RViz, image_proc) take K, which a round trip through our own reader (P first) never looks at.
    msg = camera_info_from_intrinsics(PinholeIntrinsics(640, 480, 500.0, 510.0, 319.5, 239.5), frame_id="cam")
    assert (msg.width, msg.height, msg.header.frame_id) == (640, 480, "cam")
    assert list(msg.k) == [500.0, 0.0, 319.5, 0.0, 510.0, 239.5, 0.0, 0.0, 1.0]
    assert list(msg.p) == [500.0, 0.0, 319.5, 0.0, 0.0, 510.0, 239.5, 0.0, 0.0, 0.0, 1.0, 0.0]
    assert list(msg.r) == [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0] and list(msg.d) == [0.0] * 5


def test_camera_info_reads_p_over_a_different_k_and_all_of_k_alone():
    # a rectified camera: P (the rectified image's intrinsics) differs from K (the raw one's) and is what applies
    k = [400.0, 0.0, 320.0, 0.0, 410.0, 240.0, 0.0, 0.0, 1.0]
    p = [500.0, 0.0, 300.0, 0.0, 0.0, 510.0, 200.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    assert intrinsics_from_camera_info(CameraInfo(width=640, height=480, k=k, p=p)) == \
        PinholeIntrinsics(640, 480, 500.0, 510.0, 300.0, 200.0)
    assert intrinsics_from_camera_info(CameraInfo(width=640, height=480, k=k)) == \
        PinholeIntrinsics(640, 480, 400.0, 410.0, 320.0, 240.0)


@pytest.mark.parametrize("encoding, pixel", [
    ("rgb8", [10, 20, 30]), ("bgr8", [30, 20, 10]), ("rgba8", [10, 20, 30, 99]), ("bgra8", [30, 20, 10, 99]),
])
def test_each_colour_encoding_comes_out_as_rgb(encoding, pixel):
    image = np.array([[pixel]], dtype=np.uint8)
    assert color_to_rgb(image, encoding).tolist() == [[[10, 20, 30]]]
