"""The cell's static scene (table and parked arm) seen by the camera, rendered once instead of every frame.

TinyRenderer is fill-bound: the table plane covers every pixel and costs most of a 640x480 frame, and the
Panda's meshes cost a vertex pass even with the arm folded out of view. Neither changes between frames
while the arm is parked, so the cell's own PyBullet client holds them without visual shapes (physics
unchanged) and a private client holds their visual twins. A frame is then a render of the objects alone,
composited over the backdrop with the z-test TinyRenderer would have done (the nearer surface wins, in
z-buffer values, so an object face that dips below the table stays hidden exactly as before).

TinyRenderer draws a link's collision shapes when it has no visual shape, so "without visual shapes" means
a copy of the URDF whose every visual geometry is a mesh of one degenerate triangle, which covers no pixel
(`invisible_urdf`, in urdf_copies.py); collision shapes, inertials and joints are the original's.

The backdrop is re-rendered whenever the camera or the arm's joint angles change by more than
`joint_tolerance` (the arm held at home drifts by far less than that while the scene settles), so a frame
with the arm elsewhere still shows it. Table pixels get their depth from the camera model, the ray-plane
intersection with the table top (z = 0), which is what the z-buffer approximates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p
import pybullet_data

from .arm import PANDA_URDF
from .urdf_copies import invisible_urdf  # noqa: F401  (the cell loads its copies from here)

TABLE_URDF = "plane.urdf"  # its top is the plane z = 0
TABLE_TOP_Z = 0.0
JOINT_TOLERANCE_RAD = 1e-3  # ~0.1 mm at the hand's ~1 m from the base: far below a pixel (~1.2 mm at 0.7 m)


@dataclass(frozen=True)
class BackdropFrame:
    rgb: np.ndarray  # (H, W, 3) uint8
    zbuffer: np.ndarray  # (H, W) float32 as TinyRenderer returns it (1 = nothing hit)
    depth: np.ndarray  # (H, W) float32 metres along optical z, NaN = nothing hit
    bodies: np.ndarray  # (H, W) int32 body ids in the cell's client (-1 = nothing hit)


def table_depth(camera) -> np.ndarray:
    """(H, W) float32 depth along optical z of the table plane at every pixel (NaN where the ray misses it)."""
    k = camera.intrinsics
    cols, rows = np.meshgrid(np.arange(k.width, dtype=np.float64), np.arange(k.height, dtype=np.float64))
    rays_optical = np.stack([(cols - k.cx) / k.fx, (rows - k.cy) / k.fy, np.ones_like(cols)], axis=-1)
    ray_z = rays_optical @ np.asarray(camera.rotation, dtype=np.float64)[2]  # world z of each ray (optical z = 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = (TABLE_TOP_Z - float(camera.config.eye[2])) / ray_z  # optical z is 1 per unit of the ray
    depth[~(depth > 0)] = np.nan
    return depth.astype(np.float32)


class StaticBackdrop:
    """Visual twins of the table and the arm in a private DIRECT client, and their cached render."""

    def __init__(self, joint_tolerance: float = JOINT_TOLERANCE_RAD):
        self.joint_tolerance = joint_tolerance
        self.client = p.connect(p.DIRECT)
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.client)
        self._table = p.loadURDF(TABLE_URDF, physicsClientId=self.client)
        self._arm = p.loadURDF(PANDA_URDF, (0.0, 0.0, 0.0), useFixedBase=True, physicsClientId=self.client)
        self._joints = [j for j in range(p.getNumJoints(self._arm, physicsClientId=self.client))
                        if p.getJointInfo(self._arm, j, physicsClientId=self.client)[2] != p.JOINT_FIXED]
        self.renders = 0  # backdrop renders so far (the cache's misses)
        self._cached: tuple | None = None  # (camera key, joint angles, BackdropFrame)
        self.bind(-1, -1, -1)

    def bind(self, client: int, table_body: int, arm_body: int) -> None:
        """Follow the table and arm of the cell's (possibly rebuilt) client."""
        self.source_client, self.table_body, self.arm_body = client, table_body, arm_body
        self._cached = None  # its body ids belong to the old client

    def close(self) -> None:
        if self.client >= 0 and p.isConnected(self.client):
            p.disconnect(self.client)
        self.client = -1

    def _arm_angles(self) -> np.ndarray:
        states = p.getJointStates(self.arm_body, self._joints, physicsClientId=self.source_client)
        return np.array([s[0] for s in states])

    def frame(self, camera) -> BackdropFrame:
        """The backdrop for `camera` (an RGBDCamera) with the arm as it stands now in the cell's client."""
        angles = self._arm_angles()
        key = (camera.view_matrix, camera.projection_matrix, camera.config.width, camera.config.height)
        if self._cached is not None:
            cached_key, cached_angles, frame = self._cached
            if cached_key == key and np.max(np.abs(cached_angles - angles)) <= self.joint_tolerance:
                return frame
        frame = self._render(camera, angles)
        self._cached = (key, angles, frame)
        return frame

    def _render(self, camera, angles: np.ndarray) -> BackdropFrame:
        for joint, angle in zip(self._joints, angles):
            p.resetJointState(self._arm, joint, float(angle), physicsClientId=self.client)
        c = camera.config
        _, _, rgba, zbuffer, seg = p.getCameraImage(
            c.width, c.height, camera.view_matrix, camera.projection_matrix,
            renderer=p.ER_TINY_RENDERER, physicsClientId=self.client)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(c.height, c.width, 4)[:, :, :3].copy()
        zbuffer = np.asarray(zbuffer, dtype=np.float32).reshape(c.height, c.width)
        seg = np.asarray(seg, dtype=np.int64).reshape(c.height, c.width)
        local = np.where(seg >= 0, seg & ((1 << 24) - 1), -1)
        bodies = np.full(local.shape, -1, dtype=np.int32)
        bodies[local == self._table] = self.table_body
        bodies[local == self._arm] = self.arm_body
        depth = camera.depth_from_zbuffer(zbuffer)
        on_table = local == self._table
        depth[on_table] = table_depth(camera)[on_table]
        self.renders += 1
        for array in (rgb, zbuffer, depth, bodies):
            array.flags.writeable = False  # shared by every frame until the next miss
        return BackdropFrame(rgb, zbuffer, depth, bodies)
