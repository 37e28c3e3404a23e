"""RGB-D frame -> world points -> orthographic colour and depth heightmaps (pure numpy).

Geometry, as small functions on arrays (no rclpy, no ROS messages):

- Pixel (u = column, v = row) with depth d back-projects in the optical frame (z forward,
  x right, y down) to d * ((u - cx) / fx, (v - cy) / fy, 1). Rotated into `world` that is
  d * ray(u, v) with ray = R @ ((u - cx) / fx, (v - cy) / fy, 1), so a world point is
  p = t + d * ray. This ray form *is* the definition both the fast path and the reference
  (reference.py) evaluate, element by element, so their points agree to the last bit.
- A point is kept when it lies in the workspace box (half-open on x, y and z) and its cell
  (row = floor((y - y_min) / res), col = floor((x - x_min) / res)) lies in the grid.
- Each cell keeps its highest point; among points of exactly equal z the one with the
  largest flat pixel index (v * W + u, row-major) wins. That is what a stable sort by z
  followed by last-write-wins assignment gives, and what the reference does.
- Depth heightmap = z - z_min (float32), NaN where no point fell; colour 0 there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cell_contract.grid import HeightmapGrid


class FrameError(ValueError):
    """This frame (images, intrinsics or pose) cannot be turned into a heightmap."""


@dataclass(frozen=True)
class CameraPose:
    """Pose of `camera_color_optical_frame` in `world`: position (m) and unit quaternion xyzw."""

    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]

    @staticmethod
    def from_arrays(position, quaternion_xyzw) -> "CameraPose":
        """Validate and normalise; raise FrameError on NaN/inf or a zero quaternion."""
        p = np.asarray(position, dtype=np.float64).reshape(-1)
        q = np.asarray(quaternion_xyzw, dtype=np.float64).reshape(-1)
        if p.size != 3 or q.size != 4:
            raise FrameError(f"pose needs 3 position and 4 quaternion values, got {p.size} and {q.size}")
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            raise FrameError(f"pose is not finite: position {p.tolist()}, quaternion {q.tolist()}")
        norm = float(np.linalg.norm(q))
        if norm < 1e-6:
            raise FrameError(f"pose quaternion has zero norm: {q.tolist()}")
        q = q / norm
        return CameraPose(tuple(float(v) for v in p), tuple(float(v) for v in q))

    def rotation(self) -> np.ndarray:
        return quaternion_to_rotation(self.quaternion)


def quaternion_to_rotation(q_xyzw) -> np.ndarray:
    """(3, 3) rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = (float(v) for v in q_xyzw)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def rotation_to_quaternion(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """Inverse of quaternion_to_rotation (for tools and tests that build poses from axes)."""
    m = np.asarray(rotation, dtype=np.float64)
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
    return tuple(float(v) for v in q)


def camera_rays(intrinsics, rotation: np.ndarray) -> np.ndarray:
    """World directions of every pixel's ray, (3, H*W) float64, row-major pixel order.

    `intrinsics` has width, height, fx, fy, cx, cy (cell_contract.images.PinholeIntrinsics).
    Written as explicit products and sums (no BLAS) so the result is the same bits on every
    call and every machine; the reference and the fast path both use it.
    """
    u = np.arange(intrinsics.width, dtype=np.float64)
    v = np.arange(intrinsics.height, dtype=np.float64)
    a = np.broadcast_to((u - intrinsics.cx) / intrinsics.fx, (intrinsics.height, intrinsics.width)).reshape(-1)
    b = np.broadcast_to(((v - intrinsics.cy) / intrinsics.fy)[:, None], (intrinsics.height, intrinsics.width)).reshape(-1)
    r = np.asarray(rotation, dtype=np.float64)
    return np.stack([r[i, 0] * a + r[i, 1] * b + r[i, 2] for i in range(3)])


def check_frame(color: np.ndarray, depth: np.ndarray, intrinsics) -> None:
    """Raise FrameError unless colour (H, W, 3) uint8, depth (H, W) and intrinsics agree."""
    if depth.ndim != 2:
        raise FrameError(f"depth must be (H, W), got shape {depth.shape}")
    if color.ndim != 3 or color.shape[2] != 3 or color.dtype != np.uint8:
        raise FrameError(f"colour must be (H, W, 3) uint8, got {color.shape} {color.dtype}")
    if color.shape[:2] != depth.shape:
        raise FrameError(f"colour {color.shape[1]}x{color.shape[0]} and depth {depth.shape[1]}x{depth.shape[0]} differ in size")
    if (intrinsics.width, intrinsics.height) != (depth.shape[1], depth.shape[0]):
        raise FrameError(
            f"CameraInfo is {intrinsics.width}x{intrinsics.height} but the images are {depth.shape[1]}x{depth.shape[0]}")


def depth_window(rays: np.ndarray, position, workspace, margin: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel depth interval [lo, hi] (float32) outside which the pixel's point cannot lie
    in the workspace box; empty (lo > hi) for rays that miss it.

    It is a conservative superset: the box is grown by `margin` metres (far more than the
    rounding of t + d * ray) and the interval is rounded outwards to float32, so testing the
    float32 depth against it never drops a point the exact test would keep.
    """
    t = np.asarray(position, dtype=np.float64)[:, None]
    lo = np.array([workspace.x_min, workspace.y_min, workspace.z_min])[:, None] - margin
    hi = np.array([workspace.x_max, workspace.y_max, workspace.z_max])[:, None] + margin
    with np.errstate(divide="ignore", invalid="ignore"):
        a, b = (lo - t) / rays, (hi - t) / rays
    enter, leave = np.fmin(a, b), np.fmax(a, b)
    # A ray parallel to a slab (component 0) is inside it for every d or for none.
    parallel = rays == 0
    inside = (lo <= t) & (t < hi)
    enter = np.where(parallel, np.where(inside, -np.inf, np.inf), enter)
    leave = np.where(parallel, np.where(inside, np.inf, -np.inf), leave)
    near = np.maximum(enter.max(axis=0), 0.0)
    far = leave.min(axis=0)
    near32 = np.nextafter((near * (1 - 1e-6)).astype(np.float32), np.float32(-np.inf))
    far32 = np.nextafter((far * (1 + 1e-6)).astype(np.float32), np.float32(np.inf))
    return np.maximum(near32, np.float32(np.finfo(np.float32).tiny)), far32


class Projector:
    """The fast path: heightmaps and point clouds of frames, per-camera tables cached.

    The cell's camera does not move, so the rays and each pixel's depth window into the box
    are computed once per (intrinsics, pose) and every frame only does O(kept points) work:
    one float32 window test over the image, exact float64 geometry for the survivors, and
    two scatter-max passes instead of a sort.
    """

    def __init__(self, grid: HeightmapGrid = HeightmapGrid()):
        self.grid = grid
        self._key = None
        self._rays = None
        self._window = None

    def _tables(self, intrinsics, pose: CameraPose):
        key = (intrinsics.width, intrinsics.height, intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy,
               pose.position, pose.quaternion)
        if key != self._key:
            self._rays = np.ascontiguousarray(camera_rays(intrinsics, pose.rotation()))
            self._window = depth_window(self._rays, pose.position, self.grid.workspace)
            self._key = key
        return self._rays, self._window

    def rays(self, intrinsics, pose: CameraPose) -> np.ndarray:
        return self._tables(intrinsics, pose)[0]

    def points(self, color: np.ndarray, depth: np.ndarray, intrinsics, pose: CameraPose,
               workspace_only: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """World points (M, 3) float64 and colours (M, 3) uint8 of the valid pixels."""
        check_frame(color, depth, intrinsics)
        rays = self.rays(intrinsics, pose)
        d = depth.reshape(-1)
        idx = np.flatnonzero(np.isfinite(d) & (d > 0))
        dk = d[idx].astype(np.float64)
        xyz = np.empty((idx.size, 3))
        for axis in range(3):
            xyz[:, axis] = dk * rays[axis].take(idx) + pose.position[axis]
        if workspace_only:
            keep = self.grid.workspace.contains_points(xyz)
            idx, xyz = idx[keep], xyz[keep]
        return xyz, color.reshape(-1, 3).take(idx, axis=0)

    def heightmaps(self, color: np.ndarray, depth: np.ndarray, intrinsics,
                   pose: CameraPose) -> tuple[np.ndarray, np.ndarray]:
        """(rows, cols, 3) uint8 colour and (rows, cols) float32 depth heightmaps.

        `color` is RGB uint8 (H, W, 3), `depth` metres (H, W) float32; only finite depth > 0
        counts (NaN marks no return).
        """
        check_frame(color, depth, intrinsics)
        ws, res = self.grid.workspace, self.grid.resolution
        rows, cols = self.grid.shape
        trash = rows * cols  # one extra cell that collects the points the exact test rejects
        (rx, ry, rz), (near, far) = self._tables(intrinsics, pose)
        tx, ty, tz = pose.position
        d = depth.reshape(-1).astype(np.float32, copy=False)

        window = d >= near  # NaN fails both comparisons
        window &= d <= far
        idx = np.flatnonzero(window)
        m = idx.size
        dk = d.take(idx).astype(np.float64)

        # Exact geometry, the same operations in the same order as the reference:
        # p = d * ray + t per axis, cell = floor((p - min) / res).
        x = rx.take(idx)
        x *= dk
        x += tx
        y = ry.take(idx)
        y *= dk
        y += ty
        z = np.empty(m + 1)  # z[-1] = NaN is the value an empty cell reads below
        z[m] = np.nan
        zk = z[:m]
        rz.take(idx, out=zk)
        zk *= dk
        zk += tz
        keep = (x < ws.x_max) & (y < ws.y_max) & (zk >= ws.z_min) & (zk < ws.z_max)
        x -= ws.x_min
        x /= res
        y -= ws.y_min
        y /= res
        # s >= 0 <=> p >= min (IEEE subtraction keeps the sign), s < n <=> floor(s) < n.
        keep &= (x >= 0) & (x < cols) & (y >= 0) & (y < rows)
        cell = y.astype(np.int64)  # truncation == floor where kept (s >= 0)
        cell *= cols
        cell += x.astype(np.int64)
        np.putmask(cell, ~keep, trash)

        # Highest z per cell, then the largest pixel index among the points that reach it.
        best = np.full(trash + 1, -np.inf)
        np.maximum.at(best, cell, zk)
        top = np.flatnonzero(zk == best.take(cell))
        winner = np.full(trash + 1, -1, dtype=np.int64)
        np.maximum.at(winner, cell.take(top), top)
        winner = winner[:trash]

        depth_map = (z.take(winner) - ws.z_min).astype(np.float32)  # -1 -> NaN: empty
        color_map = color.reshape(-1, 3).take(idx.take(winner, mode="clip"), axis=0)
        color_map[winner < 0] = 0
        return color_map.reshape(rows, cols, 3), depth_map.reshape(rows, cols)
