"""Synthetic RGB-D frames with known answers: a table plane and boxes, ray cast in numpy.

Used by the tests and the bench; no ROS. A pixel's world ray from `camera_rays` has unit
optical-z component, so the ray parameter at a hit *is* the registered depth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cell_contract.geometry import PinholeIntrinsics, optical_rotation, rotation_to_quaternion

from .projection import CameraPose, camera_rays


Intrinsics = PinholeIntrinsics  # the cell's camera model, ROS-free


@dataclass(frozen=True)
class Box:
    """A box standing on (or floating above) the table: centre, full size, yaw about +z, colour."""

    center: tuple[float, float, float]
    size: tuple[float, float, float]
    yaw: float = 0.0
    color: tuple[int, int, int] = (200, 40, 40)


def default_intrinsics(width: int = 640, height: int = 480, fov_x_deg: float = 60.0) -> Intrinsics:
    fx = 0.5 * width / np.tan(np.radians(fov_x_deg) / 2)
    return Intrinsics(width, height, float(fx), float(fx), (width - 1) / 2, (height - 1) / 2)


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> CameraPose:
    """Optical-frame pose (z forward, x right, y down) at `eye` looking at `target`."""
    return CameraPose.from_arrays(np.asarray(eye, dtype=np.float64),
                                  rotation_to_quaternion(optical_rotation(eye, target, up)))


def _box_hits(origin: np.ndarray, rays: np.ndarray, box: Box) -> np.ndarray:
    """Ray parameter of the first hit with `box` (slab method in the box frame), inf on a miss."""
    c, s = np.cos(box.yaw), np.sin(box.yaw)
    to_box = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # world -> box axes
    o = to_box @ (origin - np.asarray(box.center, dtype=np.float64))
    r = to_box @ rays
    half = 0.5 * np.asarray(box.size, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half[:, None] - o[:, None]) / r
        t2 = (half[:, None] - o[:, None]) / r
    near = np.nanmax(np.fmin(t1, t2), axis=0)
    far = np.nanmin(np.fmax(t1, t2), axis=0)
    return np.where((near <= far) & (near > 0), near, np.inf)


def render(intrinsics, pose: CameraPose, boxes=(), table_z: float = 0.0,
           table_color=(120, 120, 120), table_extent=None, texture: bool = False):
    """Colour (H, W, 3) uint8 RGB and depth (H, W) float32 metres, NaN where nothing is hit.

    The table is the plane z = table_z, infinite unless `table_extent` = (x0, x1, y0, y1).
    `texture` gives every pixel its own colour (to check which pixel a cell kept).
    """
    rays = camera_rays(intrinsics, pose.rotation())
    origin = np.asarray(pose.position, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_table = (table_z - origin[2]) / rays[2]
    t_table = np.where(t_table > 0, t_table, np.inf)
    if table_extent is not None:
        hx = origin[0] + t_table * rays[0]
        hy = origin[1] + t_table * rays[1]
        x0, x1, y0, y1 = table_extent
        t_table = np.where((hx >= x0) & (hx < x1) & (hy >= y0) & (hy < y1), t_table, np.inf)
    depth = t_table
    color = np.broadcast_to(np.asarray(table_color, dtype=np.uint8), (depth.size, 3)).copy()
    for box in boxes:
        t_box = _box_hits(origin, rays, box)
        nearer = t_box < depth
        depth = np.where(nearer, t_box, depth)
        color[nearer] = box.color
    if texture:
        ids = np.arange(depth.size)
        color = np.stack([ids % 251, (ids // 251) % 241, (ids // 60491) % 239], axis=1).astype(np.uint8)
    shape = (intrinsics.height, intrinsics.width)
    depth = np.where(np.isfinite(depth), depth, np.nan).astype(np.float32)
    return color.reshape(*shape, 3), depth.reshape(shape)


def to_16uc1(depth_m: np.ndarray) -> np.ndarray:
    """Metres (NaN = none) -> millimetres uint16 (0 = none), as a 16UC1 camera would send."""
    mm = np.where(np.isfinite(depth_m), np.round(depth_m * 1000.0), 0)
    return np.clip(mm, 0, 65535).astype(np.uint16)


def bench_scene(width: int = 640, height: int = 480):
    """The cell's default view with eight boxes on the table: the bench's frame.

    The camera copies grasp_sim_node's default (eye (0.5, 0, 0.7) looking straight down,
    image top towards +x, 45 degree vertical field of view), so about half the pixels land
    in the workspace, as in the running cell.
    """
    fy = (height / 2) / np.tan(np.radians(45.0) / 2)
    intrinsics = Intrinsics(width, height, float(fy), float(fy), (width - 1) / 2, (height - 1) / 2)
    pose = look_at(eye=(0.5, 0.0, 0.7), target=(0.5, 0.0, 0.0), up=(1.0, 0.0, 0.0))
    rng = np.random.default_rng(7)
    boxes = []
    for _ in range(8):
        size = rng.uniform(0.02, 0.06, size=3)
        center = (rng.uniform(0.32, 0.68), rng.uniform(-0.18, 0.18), size[2] / 2)
        boxes.append(Box(tuple(center), tuple(size), float(rng.uniform(0, np.pi)),
                         tuple(int(c) for c in rng.integers(30, 255, size=3))))
    color, depth = render(intrinsics, pose, boxes, table_extent=(0.1, 0.9, -0.4, 0.4))
    return color, depth, intrinsics, pose
