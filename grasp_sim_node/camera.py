"""A pinhole RGB-D camera rendered by PyBullet's TinyRenderer.

The OpenGL view/projection PyBullet uses is turned into the ROS conventions: an optical
frame (z forward, x right, y down) posed in `world`, intrinsics with pixel centres at
integer coordinates (cx = (W - 1) / 2), and metric depth along optical z linearised from
the z-buffer, NaN where no surface is hit.

With a `backdrop` (grasp_sim_node.backdrop) the table and the parked arm are not drawn every frame: the
frame renders the objects alone and keeps, per pixel, the nearer of them and the cached static scene.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from cell_contract.geometry import PinholeIntrinsics, optical_rotation, rotation_to_quaternion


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


class RGBDCamera:
    def __init__(self, client: int, config: CameraConfig = CameraConfig(), backdrop=None):
        if config.width <= 0 or config.height <= 0:
            raise ValueError(f"camera size must be positive, got {config.width}x{config.height}")
        self.client = client
        self.config = config
        self.backdrop = backdrop  # a StaticBackdrop, or None: every frame draws the whole scene
        self.rotation = optical_rotation(config.eye, config.target, config.up)
        self.view_matrix = tuple(p.computeViewMatrix(config.eye, config.target, config.up))
        self.projection_matrix = tuple(p.computeProjectionMatrixFOV(
            config.vertical_fov_deg, config.width / config.height, config.near, config.far))

    @property
    def intrinsics(self) -> PinholeIntrinsics:
        c = self.config
        fy = (c.height / 2.0) / math.tan(math.radians(c.vertical_fov_deg) / 2.0)
        return PinholeIntrinsics(c.width, c.height, fy, fy, (c.width - 1) / 2.0, (c.height - 1) / 2.0)

    @property
    def pose(self) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
        """Optical frame in `world`: position, quaternion (x, y, z, w)."""
        return tuple(float(v) for v in self.config.eye), rotation_to_quaternion(self.rotation)

    def depth_from_zbuffer(self, zbuffer: np.ndarray) -> np.ndarray:
        """Metric depth along optical z of OpenGL z-buffer values (NaN where nothing was hit)."""
        c = self.config
        zbuffer = np.asarray(zbuffer, dtype=np.float64)
        depth = (c.far * c.near / (c.far - (c.far - c.near) * zbuffer)).astype(np.float32)
        depth[zbuffer >= 1.0] = np.nan
        return depth

    def render(self, segmentation: bool = False):
        """(H, W, 3) uint8 RGB and (H, W) float32 depth in metres along optical z (NaN = no hit);
        with `segmentation`, also (H, W) int32 PyBullet body ids (-1 = no body)."""
        c = self.config
        flags = 0 if segmentation else p.ER_NO_SEGMENTATION_MASK
        _, _, rgba, zbuffer, seg = p.getCameraImage(
            c.width, c.height, self.view_matrix, self.projection_matrix,
            renderer=p.ER_TINY_RENDERER, flags=flags, physicsClientId=self.client,
        )
        rgba = np.asarray(rgba, dtype=np.uint8).reshape(c.height, c.width, 4)
        zbuffer = np.asarray(zbuffer, dtype=np.float32).reshape(c.height, c.width)
        bodies = None
        if segmentation:
            bodies = np.asarray(seg, dtype=np.int64).reshape(c.height, c.width)
            bodies = np.where(bodies >= 0, bodies & ((1 << 24) - 1), -1).astype(np.int32)  # low 24 bits: body id
        if self.backdrop is None:
            rgb, depth = rgba[:, :, :3].copy(), self.depth_from_zbuffer(zbuffer)
        else:
            rgb, depth, bodies = self._over_backdrop(rgba, zbuffer, bodies)
        return (rgb, depth) if not segmentation else (rgb, depth, bodies)

    def _over_backdrop(self, rgba: np.ndarray, zbuffer: np.ndarray, bodies: np.ndarray | None):
        """Composite the objects-only render over the static scene: TinyRenderer's own z-test (the
        smaller z-buffer value wins), so the result is the frame of the whole scene."""
        back = self.backdrop.frame(self)
        nearer = zbuffer < back.zbuffer
        rgb = back.rgb.copy()
        rgb[nearer] = rgba[:, :, :3][nearer]
        depth = back.depth.copy()
        depth[nearer] = self.depth_from_zbuffer(zbuffer[nearer])
        if bodies is not None:
            bodies = np.where(nearer, bodies, back.bodies)
        return rgb, depth, bodies
