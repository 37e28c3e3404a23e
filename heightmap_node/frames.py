"""sensor_msgs / geometry_msgs -> the arrays projection.py works on (no rclpy).

Every check that can fail on a bad message lives here and raises FrameError with a reason
a user can act on; the node logs it and drops the frame.
"""

from __future__ import annotations

import numpy as np

from cell_contract.geometry import quaternion_problem
from cell_contract.images import (
    COLOR_ENCODINGS,
    DEPTH_ENCODINGS,
    ImageFormatError,
    PinholeIntrinsics,
    color_to_rgb,
    depth_to_metres,
    image_to_numpy,
    intrinsics_from_camera_info,
)
from cell_contract.names import WORLD_FRAME

from .projection import CameraPose, FrameError, check_frame


def decode_color(msg) -> np.ndarray:
    """Colour Image (rgb8, bgr8, rgba8, bgra8) -> (H, W, 3) uint8 RGB."""
    if msg.encoding not in COLOR_ENCODINGS:
        raise FrameError(f"colour encoding {msg.encoding!r} not supported (use {', '.join(COLOR_ENCODINGS)})")
    try:
        return color_to_rgb(image_to_numpy(msg), msg.encoding)
    except ImageFormatError as error:
        raise FrameError(f"colour image: {error}") from None


def decode_depth(msg) -> np.ndarray:
    """Depth Image (32FC1 metres, 16UC1 millimetres) -> (H, W) float32 metres, NaN = no return."""
    if msg.encoding not in DEPTH_ENCODINGS:
        raise FrameError(f"depth encoding {msg.encoding!r} not supported (use {', '.join(DEPTH_ENCODINGS)})")
    try:
        return depth_to_metres(image_to_numpy(msg), msg.encoding)
    except ImageFormatError as error:
        raise FrameError(f"depth image: {error}") from None


def decode_intrinsics(msg) -> PinholeIntrinsics:
    """CameraInfo -> pinhole intrinsics (P, or K when P is all zeros)."""
    try:
        return intrinsics_from_camera_info(msg)
    except ImageFormatError as error:
        raise FrameError(f"camera_info: {error}") from None


def decode_pose(msg, world_frame: str = WORLD_FRAME) -> CameraPose:
    """PoseStamped of the optical frame in `world_frame` -> CameraPose (finite, unit quaternion)."""
    frame = msg.header.frame_id
    if frame not in ("", world_frame):
        raise FrameError(f"camera pose is in frame {frame!r}; expected {world_frame!r}")
    p, q = msg.pose.position, msg.pose.orientation
    problem = quaternion_problem(q.x, q.y, q.z, q.w)  # the cell's rule: finite and unit length
    if problem:
        raise FrameError(f"camera pose: {problem}")
    return CameraPose.from_arrays((p.x, p.y, p.z), (q.x, q.y, q.z, q.w))


def decode_frame(color_msg, depth_msg, intrinsics: PinholeIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Both images of one frame, checked against each other and the intrinsics."""
    color = decode_color(color_msg)
    depth = decode_depth(depth_msg)
    check_frame(color, depth, intrinsics)
    return color, depth
