"""Small pure geometry helpers on poses (quaternions are (x, y, z, w), as in ROS)."""

from __future__ import annotations

import math

import numpy as np

UNIT_QUATERNION_TOLERANCE = 1e-3


def yaw_to_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """Rotation about +z by `yaw` radians."""
    return (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    """Heading of the rotated x axis in the world xy plane, in (-pi, pi]."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quaternion_problem(x: float, y: float, z: float, w: float) -> str | None:
    """Why a quaternion is unusable (non-finite or not unit length), or None."""
    q = np.array([x, y, z, w], dtype=float)
    if not np.all(np.isfinite(q)):
        return "non-finite orientation"
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > UNIT_QUATERNION_TOLERANCE:
        return f"orientation quaternion has norm {norm:.4f}, expected 1"
    return None


def quaternion_to_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    """3x3 rotation matrix of a unit quaternion."""
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
