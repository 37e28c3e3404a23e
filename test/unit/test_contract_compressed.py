"""image_transport's compressed and compressedDepth formats (cell_contract.compressed), on frames
the sim renders: round trips within JPEG error and 1 mm, the header laid out as
compressed_depth_image_transport writes it, bad messages refused with a clear error."""

import struct

import cv2
import numpy as np
import pytest
from sensor_msgs.msg import CompressedImage

from cell_contract.compressed import (
    JPEG_FORMAT, compressed_color, compressed_depth, decode_color, decode_depth, depth_png_bytes,
)
from cell_contract.images import ImageFormatError
from grasp_sim_node.cell import CellConfig, GraspCell


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(255.0 ** 2 / mse)


@pytest.fixture(scope="module")
def frame():
    cell = GraspCell(CellConfig(seed=5))
    try:
        return cell.render()
    finally:
        cell.close()


def test_jpeg_round_trip_is_within_jpeg_error(frame):
    rgb, _ = frame
    msg = compressed_color(rgb, frame_id="camera_color_optical_frame")
    assert msg.format == JPEG_FORMAT
    assert bytes(msg.data[:2]) == b"\xff\xd8"
    decoded = decode_color(msg)
    assert decoded.shape == rgb.shape and decoded.dtype == np.uint8
    assert psnr(decoded, rgb) >= 35.0
    # colours, not just brightness: the channel order survives (RGB in, RGB out)
    assert np.abs(decoded.mean(axis=(0, 1)) - rgb.mean(axis=(0, 1))).max() < 2.0
    assert len(msg.data) * 20 < rgb.nbytes


def test_compressed_depth_32fc1_is_within_a_millimetre_and_keeps_nan(frame):
    _, depth = frame
    depth = depth.copy()
    depth[:10, :10] = np.nan  # no surface hit
    depth[10:20, :10] = 12.0  # beyond depth_max: invalid, as upstream codes it
    msg = compressed_depth(depth)
    assert msg.format == "32FC1; compressedDepth png"
    kind, a, b = struct.unpack_from("<iff", bytes(msg.data))
    assert (kind, a, b) == (0, pytest.approx(100.0 * 101.0), pytest.approx(1.0 - 10100.0 / 10.0))
    assert bytes(msg.data[12:16]) == b"\x89PNG"
    decoded, encoding = decode_depth(msg)
    assert encoding == "32FC1" and decoded.dtype == np.float32
    valid = np.isfinite(depth) & (depth < 10.0)
    assert np.array_equal(np.isnan(decoded), ~valid)
    assert np.abs(decoded[valid] - depth[valid]).max() <= 0.001
    # what a reader without this module does: strip 12 bytes, PNG-decode, undo the inverse depth
    values = cv2.imdecode(np.frombuffer(bytes(msg.data)[12:], np.uint8), cv2.IMREAD_UNCHANGED)
    assert values.dtype == np.uint16
    np.testing.assert_allclose(a / (values[valid].astype(np.float64) - b), depth[valid], atol=0.001)


def test_compressed_depth_16uc1_millimetres_are_exact():
    rng = np.random.default_rng(0)
    millimetres = rng.integers(0, 9000, size=(48, 64)).astype(np.uint16)
    msg = CompressedImage(format="16UC1; compressedDepth png", data=depth_png_bytes(millimetres, "16UC1"))
    decoded, encoding = decode_depth(msg)
    assert encoding == "16UC1"
    np.testing.assert_array_equal(decoded, millimetres)


@pytest.mark.parametrize("data, fmt", [
    (b"", JPEG_FORMAT),
    (b"not an image at all", JPEG_FORMAT),
    (b"\xff\xd8 truncated jpeg", JPEG_FORMAT),
    (b"\x00" * 12, "32FC1; compressedDepth png"),
    (struct.pack("<iff", 0, 10100.0, -1009.0) + b"garbage", "32FC1; compressedDepth png"),
    (struct.pack("<iff", 0, float("nan"), 0.0) + bytes(cv2.imencode(".png", np.ones((4, 4), np.uint16))[1]),
     "32FC1; compressedDepth png"),
    (struct.pack("<iff", 0, 0.0, 0.0) + bytes(cv2.imencode(".png", np.ones((4, 4), np.uint16))[1]),
     "32FC1; compressedDepth rvl"),
])
def test_bad_messages_raise_a_clear_error(data, fmt):
    msg = CompressedImage(format=fmt, data=data)
    with pytest.raises(ImageFormatError):
        decode_depth(msg) if "compressedDepth" in fmt else decode_color(msg)


def test_bad_inputs_to_the_encoders_are_refused():
    with pytest.raises(ImageFormatError):
        compressed_color(np.zeros((4, 4), np.uint8))
    with pytest.raises(ImageFormatError):
        compressed_depth(np.zeros((4, 4), np.float32), encoding="8UC1")
    with pytest.raises(ImageFormatError):
        decode_color(compressed_depth(np.ones((4, 4), np.float32)))
