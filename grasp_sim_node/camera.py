"""A pinhole RGB-D camera rendered by PyBullet's TinyRenderer.

The OpenGL view/projection PyBullet uses is turned into the ROS conventions: an optical
frame (z forward, x right, y down) posed in `world`, intrinsics with pixel centres at
integer coordinates (cx = (W - 1) / 2), and metric depth along optical z linearised from
the z-buffer, NaN where no surface is hit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from cell_contract.images import PinholeIntrinsics


@dataclass(frozen=True)
class CameraConfig:
    width: int = 640
    height: int = 480
    vertical_fov_deg: float = 45.0
    eye: tuple[float, float, float] = (0.5, 0.0, 0.7)
    target: tuple[float, float, float] = (0.5, 0.0, 0.0)
    up: tuple[float, float, float] = (1.0, 0.0, 0.0)  # image top points to world +x
    near: float = 0.05
    far: float = 2.0


def optical_rotation(eye, target, up) -> np.ndarray:
    """Columns = optical x (right), y (down), z (forward) axes in `world`."""
    forward = np.subtract(target, eye).astype(float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-9:
        raise ValueError("camera up vector is parallel to the viewing direction")
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return np.stack([right, down, forward], axis=1)


def rotation_to_quaternion(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """3x3 rotation -> (x, y, z, w), via Shepperd's method (stable for any rotation)."""
    m = rotation
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = (0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s)
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = ((m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = ((m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s)
    norm = math.sqrt(sum(c * c for c in q))
    return tuple(c / norm for c in q)


class RGBDCamera:
    def __init__(self, client: int, config: CameraConfig = CameraConfig()):
        if config.width <= 0 or config.height <= 0:
            raise ValueError(f"camera size must be positive, got {config.width}x{config.height}")
        self.client = client
        self.config = config
        self.rotation = optical_rotation(config.eye, config.target, config.up)
        self._view = p.computeViewMatrix(config.eye, config.target, config.up)
        self._projection = p.computeProjectionMatrixFOV(
            config.vertical_fov_deg, config.width / config.height, config.near, config.far)

    @property
    def intrinsics(self) -> PinholeIntrinsics:
        c = self.config
        fy = (c.height / 2.0) / math.tan(math.radians(c.vertical_fov_deg) / 2.0)
        return PinholeIntrinsics(c.width, c.height, fy, fy, (c.width - 1) / 2.0, (c.height - 1) / 2.0)

    @property
    def pose(self) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
        """Optical frame in `world`: position, quaternion (x, y, z, w)."""
        return tuple(float(v) for v in self.config.eye), rotation_to_quaternion(self.rotation)

    def render(self) -> tuple[np.ndarray, np.ndarray]:
        """(H, W, 3) uint8 RGB and (H, W) float32 depth in metres along optical z (NaN = no hit)."""
        c = self.config
        _, _, rgba, zbuffer, _ = p.getCameraImage(
            c.width, c.height, self._view, self._projection,
            renderer=p.ER_TINY_RENDERER, flags=p.ER_NO_SEGMENTATION_MASK, physicsClientId=self.client,
        )
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(c.height, c.width, 4)[:, :, :3].copy()
        zbuffer = np.asarray(zbuffer, dtype=np.float64).reshape(c.height, c.width)
        depth = (c.far * c.near / (c.far - (c.far - c.near) * zbuffer)).astype(np.float32)
        depth[zbuffer >= 1.0] = np.nan
        return rgb, depth
