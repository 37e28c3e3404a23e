"""sensor_msgs Image / CameraInfo / PointCloud2 <-> numpy (cv_bridge and sensor_msgs_py
are not in the pip wheels, so the cell carries its own, validated, conversions)."""

from __future__ import annotations

import numpy as np
from sensor_msgs.msg import CameraInfo, Image, PointCloud2, PointField

from .geometry import PinholeIntrinsics  # noqa: F401  (re-exported: part of this module's API)

# encoding -> (numpy dtype, channels)
ENCODINGS: dict[str, tuple[np.dtype, int]] = {
    "rgb8": (np.dtype(np.uint8), 3),
    "bgr8": (np.dtype(np.uint8), 3),
    "rgba8": (np.dtype(np.uint8), 4),
    "bgra8": (np.dtype(np.uint8), 4),
    "mono8": (np.dtype(np.uint8), 1),
    "32FC1": (np.dtype(np.float32), 1),
    "32FC3": (np.dtype(np.float32), 3),  # /policy/q_maps: three float layers of one grid
    "16UC1": (np.dtype(np.uint16), 1),
}
COLOR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8")
DEPTH_ENCODINGS = ("32FC1", "16UC1")
MAX_IMAGE_PIXELS = 4096 * 4096  # refuse absurd sizes before allocating anything


class ImageFormatError(ValueError):
    """The message cannot be read as the image it claims to be."""


def image_to_numpy(msg: Image) -> np.ndarray:
    """View an Image as an (H, W) or (H, W, C) array (a copy, native byte order)."""
    if msg.encoding not in ENCODINGS:
        raise ImageFormatError(f"unknown encoding {msg.encoding!r} (supported: {', '.join(ENCODINGS)})")
    dtype, channels = ENCODINGS[msg.encoding]
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    if height <= 0 or width <= 0:
        raise ImageFormatError(f"empty image {width}x{height}")
    if height * width > MAX_IMAGE_PIXELS:
        raise ImageFormatError(f"image {width}x{height} exceeds {MAX_IMAGE_PIXELS} pixels")
    row_bytes = width * channels * dtype.itemsize
    if step < row_bytes:
        raise ImageFormatError(f"step {step} < width*channels*itemsize {row_bytes}")
    if len(msg.data) < step * height:
        raise ImageFormatError(f"data has {len(msg.data)} bytes, expected step*height = {step * height}")
    raw = np.frombuffer(msg.data, dtype=np.uint8, count=step * height)
    if step != row_bytes:  # drop row padding (one copy, then contiguous)
        raw = raw.reshape(height, step)[:, :row_bytes].reshape(-1)
    order = ">" if msg.is_bigendian else "<"
    array = raw.view(dtype.newbyteorder(order)).astype(dtype, copy=True)  # the one copy we own
    if channels == 1:
        return array.reshape(height, width)
    return array.reshape(height, width, channels)


def numpy_to_image(array: np.ndarray, encoding: str, stamp=None, frame_id: str = "") -> Image:
    """Pack an array into an Image with the given encoding (little-endian, dense rows)."""
    if encoding not in ENCODINGS:
        raise ImageFormatError(f"unknown encoding {encoding!r}")
    dtype, channels = ENCODINGS[encoding]
    array = np.ascontiguousarray(array, dtype=dtype.newbyteorder("<"))
    expected_ndim = 2 if channels == 1 else 3
    if array.ndim != expected_ndim or (channels > 1 and array.shape[2] != channels):
        raise ImageFormatError(f"array of shape {array.shape} does not fit encoding {encoding}")
    msg = Image()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.height, msg.width = int(array.shape[0]), int(array.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = int(array.shape[1] * channels * dtype.itemsize)
    msg.data = array.tobytes()
    return msg


def color_to_rgb(image: np.ndarray, encoding: str) -> np.ndarray:
    """Any supported colour encoding -> (H, W, 3) uint8 RGB."""
    if encoding == "rgb8":
        return image
    if encoding == "bgr8":
        return image[:, :, ::-1]
    if encoding == "rgba8":
        return image[:, :, :3]
    if encoding == "bgra8":
        return image[:, :, 2::-1]
    raise ImageFormatError(f"{encoding!r} is not a colour encoding ({', '.join(COLOR_ENCODINGS)})")


def depth_to_metres(image: np.ndarray, encoding: str) -> np.ndarray:
    """32FC1 (metres; NaN/inf invalid) or 16UC1 (millimetres; 0 invalid) -> float32 metres, NaN invalid."""
    if encoding == "32FC1":
        depth = image.astype(np.float32, copy=True)
        depth[~np.isfinite(depth) | (depth <= 0)] = np.nan
        return depth
    if encoding == "16UC1":
        depth = image.astype(np.float32) * np.float32(0.001)
        depth[image == 0] = np.nan
        return depth
    raise ImageFormatError(f"{encoding!r} is not a depth encoding ({', '.join(DEPTH_ENCODINGS)})")


MAX_MILLIMETRES = 65535  # the largest 16UC1 depth


def depth_to_millimetres(depth_m: np.ndarray) -> np.ndarray:
    """float metres (NaN, inf, <= 0 = no return) -> 16UC1 millimetres, rounded to nearest, 0 = no return
    (as a RealSense publishes it); depths beyond 65.535 m are no return too."""
    depth = np.asarray(depth_m, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(depth) & (depth > 0)
        millimetres = np.where(valid, np.rint(np.where(valid, depth, 0.0) * 1000.0), 0.0)
    millimetres[millimetres > MAX_MILLIMETRES] = 0
    return millimetres.astype(np.uint16)


def camera_info_from_intrinsics(intr: PinholeIntrinsics, stamp=None, frame_id: str = "") -> CameraInfo:
    msg = CameraInfo()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.width, msg.height = intr.width, intr.height
    msg.distortion_model = "plumb_bob"
    msg.d = [0.0] * 5
    msg.k = [intr.fx, 0.0, intr.cx, 0.0, intr.fy, intr.cy, 0.0, 0.0, 1.0]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    msg.p = [intr.fx, 0.0, intr.cx, 0.0, 0.0, intr.fy, intr.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return msg


def intrinsics_from_camera_info(msg: CameraInfo) -> PinholeIntrinsics:
    """Read fx, fy, cx, cy from P (or K when P is all zeros); raise on unusable values."""
    p, k = np.asarray(msg.p, dtype=float), np.asarray(msg.k, dtype=float)
    if p.size == 12 and np.any(p != 0):
        fx, fy, cx, cy = p[0], p[5], p[2], p[6]
    elif k.size == 9 and np.any(k != 0):
        fx, fy, cx, cy = k[0], k[4], k[2], k[5]
    else:
        raise ImageFormatError("CameraInfo has neither P nor K")
    values = np.array([fx, fy, cx, cy])
    if not np.all(np.isfinite(values)) or fx <= 0 or fy <= 0:
        raise ImageFormatError(f"CameraInfo focal lengths unusable: fx={fx}, fy={fy}")
    if msg.width <= 0 or msg.height <= 0:
        raise ImageFormatError(f"CameraInfo size {msg.width}x{msg.height} is empty")
    return PinholeIntrinsics(int(msg.width), int(msg.height), float(fx), float(fy), float(cx), float(cy))


POINT_XYZRGB_DTYPE = np.dtype(
    [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<f4")]
)


def xyzrgb_to_pointcloud2(xyz: np.ndarray, rgb: np.ndarray, stamp=None, frame_id: str = "") -> PointCloud2:
    """(N, 3) float points + (N, 3) uint8 colours -> unordered PointCloud2 with packed rgb."""
    n = int(xyz.shape[0])
    points = np.empty(n, dtype=POINT_XYZRGB_DTYPE)
    points["x"], points["y"], points["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    rgb = rgb.astype(np.uint32)
    packed = (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]
    points["rgb"] = packed.astype("<u4").view("<f4")  # PCL convention: uint32 rgb bit-cast to float32
    msg = PointCloud2()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.height, msg.width = 1, n
    msg.fields = [
        PointField(name=name, offset=offset, datatype=PointField.FLOAT32, count=1)
        for name, offset in (("x", 0), ("y", 4), ("z", 8), ("rgb", 12))
    ]
    msg.is_bigendian = False
    msg.point_step = POINT_XYZRGB_DTYPE.itemsize
    msg.row_step = msg.point_step * n
    msg.is_dense = True
    msg.data = points.tobytes()
    return msg


def pointcloud2_to_xyzrgb(msg: PointCloud2) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of xyzrgb_to_pointcloud2 (for tests and tools)."""
    points = np.frombuffer(bytes(msg.data), dtype=POINT_XYZRGB_DTYPE)
    xyz = np.stack([points["x"], points["y"], points["z"]], axis=1)
    packed = points["rgb"].view("<u4")
    rgb = np.stack([(packed >> 16) & 255, (packed >> 8) & 255, packed & 255], axis=1).astype(np.uint8)
    return xyz, rgb
