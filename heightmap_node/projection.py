"""RGB-D frame -> world points -> orthographic colour and depth heightmaps (pure numpy).

Geometry, as small functions on arrays (no rclpy, no ROS messages):

- Pixel (u = column, v = row) with depth d back-projects in the optical frame (z forward,
  x right, y down) to d * ((u - cx) / fx, (v - cy) / fy, 1). Rotated into `world` that is
  d * ray(u, v) with ray = R @ ((u - cx) / fx, (v - cy) / fy, 1), so a world point is
  p = d * ray + t. Points are float32, the precision of the depth image and of PointCloud2
  (about 0.1 um at 1 m): ray and t are rounded to float32 once, then p = d * ray + t is
  evaluated per axis in float32. The fast path and the reference (reference.py) evaluate
  exactly these operations, so their points agree to the last bit.
- Only finite depth > 0 counts. A point is kept when it lies in the workspace box, half-open
  on x, y and z, comparing float32 coordinates with the bounds as float32, and its cell
  (row = floor((y - y_min) / res), col = floor((x - x_min) / res), float32) is in the grid.
- Each cell keeps its highest point; among points of exactly equal z the one with the
  largest flat pixel index (v * W + u, row-major) wins. That is what a stable sort by z
  followed by last-write-wins assignment gives, and what the reference does.
- Depth heightmap = z - z_min (float32), NaN where no point fell; colour 0 there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cell_contract.geometry import quaternion_to_matrix
from cell_contract.grid import HeightmapGrid


MAX_POSITION = 1000.0  # metres; a camera pose beyond this is a broken message, not a camera


class FrameError(ValueError):
    """This frame (images, intrinsics or pose) cannot be turned into a heightmap."""


@dataclass(frozen=True)
class CameraPose:
    """Pose of `camera_color_optical_frame` in `world`: position (m) and unit quaternion xyzw."""

    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]

    @staticmethod
    def from_arrays(position, quaternion_xyzw) -> CameraPose:
        """Validate and normalise; raise FrameError on NaN/inf, a zero quaternion or a camera
        farther than MAX_POSITION metres from the origin (float32 geometry would be meaningless)."""
        p = np.asarray(position, dtype=np.float64).reshape(-1)
        q = np.asarray(quaternion_xyzw, dtype=np.float64).reshape(-1)
        if p.size != 3 or q.size != 4:
            raise FrameError(f"pose needs 3 position and 4 quaternion values, got {p.size} and {q.size}")
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            raise FrameError(f"pose is not finite: position {p.tolist()}, quaternion {q.tolist()}")
        if np.any(np.abs(p) > MAX_POSITION):
            raise FrameError(f"camera position {p.tolist()} is more than {MAX_POSITION:g} m from the origin")
        scale = float(np.max(np.abs(q)))
        norm = scale * float(np.linalg.norm(q / scale)) if scale > 0 else 0.0  # no overflow for huge q
        if not norm > 1e-6:
            raise FrameError(f"pose quaternion has zero norm: {q.tolist()}")
        return CameraPose(tuple(p), tuple((q / scale) / (norm / scale)))

    def __post_init__(self) -> None:
        # A coordinate that is 0 in float32 becomes +0.0 (never -0.0), so no computed z is ever
        # -0.0: the packed keys order -0.0 below +0.0, where a sort sees a tie.
        object.__setattr__(self, "position", tuple(float(v) if np.float32(v) != 0 else 0.0 for v in self.position))
        object.__setattr__(self, "quaternion", tuple(float(v) for v in self.quaternion))

    def rotation(self) -> np.ndarray:
        return quaternion_to_matrix(*self.quaternion)


def camera_rays(intrinsics, rotation: np.ndarray) -> np.ndarray:
    """World directions of every pixel's ray, (3, H*W) float32, row-major pixel order.

    `intrinsics` has width, height, fx, fy, cx, cy (cell_contract.images.PinholeIntrinsics).
    Formed in float64 as explicit products and sums (no BLAS, so the same bits on every
    machine), then rounded once to float32.
    """
    u = np.arange(intrinsics.width, dtype=np.float64)
    v = np.arange(intrinsics.height, dtype=np.float64)
    shape = (intrinsics.height, intrinsics.width)
    a = np.broadcast_to((u - intrinsics.cx) / intrinsics.fx, shape).reshape(-1)
    b = np.broadcast_to(((v - intrinsics.cy) / intrinsics.fy)[:, None], shape).reshape(-1)
    r = np.asarray(rotation, dtype=np.float64)
    return np.stack([r[i, 0] * a + r[i, 1] * b + r[i, 2] for i in range(3)]).astype(np.float32)


def back_project(depth: np.ndarray, rays: np.ndarray, position) -> np.ndarray:
    """(N, 3) float32 world points p = d * ray + t of every pixel (NaN where depth is NaN)."""
    t = np.asarray(position, dtype=np.float32)
    with np.errstate(invalid="ignore", over="ignore"):  # inf depth on a zero ray component
        return depth.reshape(-1, 1).astype(np.float32) * rays.T + t


def valid_depth(depth: np.ndarray) -> np.ndarray:
    """Mask of usable depth: finite and > 0 (NaN, inf, 0 and negatives are no return)."""
    return np.isfinite(depth) & (depth > 0)


def check_frame(color: np.ndarray, depth: np.ndarray, intrinsics) -> None:
    """Raise FrameError unless colour (H, W, 3) uint8, depth (H, W) float32 and intrinsics agree."""
    if depth.ndim != 2 or depth.dtype != np.float32:
        raise FrameError(f"depth must be (H, W) float32 metres, got {depth.shape} {depth.dtype}")
    if color.ndim != 3 or color.shape[2] != 3 or color.dtype != np.uint8:
        raise FrameError(f"colour must be (H, W, 3) uint8, got {color.shape} {color.dtype}")
    if color.shape[:2] != depth.shape:
        raise FrameError(f"colour and depth differ in size: {color.shape[1]}x{color.shape[0]} vs {depth.shape[1]}x{depth.shape[0]}")
    if (intrinsics.width, intrinsics.height) != (depth.shape[1], depth.shape[0]):
        raise FrameError(f"CameraInfo size {intrinsics.width}x{intrinsics.height} does not match the images "
                         f"{depth.shape[1]}x{depth.shape[0]}")


def depth_window(rays: np.ndarray, position, workspace, margin: float = 1e-5) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel depth interval [near, far] (float32) outside which the pixel's point cannot
    lie in the workspace box; empty (near > far) for rays that miss it.

    A conservative superset, used only to skip pixels cheaply: the box is grown by `margin`
    metres (far more than float32 rounding of d * ray + t for coordinates below ~50 m), the
    interval widened by 1e-6 relative and rounded outwards, and `near` is the smallest
    positive float32, so d > 0 is part of the test.
    """
    r = rays.astype(np.float64)
    t = np.asarray(position, dtype=np.float32).astype(np.float64)[:, None]
    lo = np.array([workspace.x_min, workspace.y_min, workspace.z_min])[:, None] - margin
    hi = np.array([workspace.x_max, workspace.y_max, workspace.z_max])[:, None] + margin
    with np.errstate(divide="ignore", invalid="ignore"):
        a, b = (lo - t) / r, (hi - t) / r
    enter, leave = np.fmin(a, b), np.fmax(a, b)
    # A ray parallel to a slab (component 0) is inside it for every d or for none.
    inside = (lo <= t) & (t < hi)
    enter = np.where(r == 0, np.where(inside, -np.inf, np.inf), enter)
    leave = np.where(r == 0, np.where(inside, np.inf, -np.inf), leave)
    near = enter.max(axis=0) * (1 - 1e-6)
    far = leave.min(axis=0) * (1 + 1e-6)
    with np.errstate(over="ignore"):
        near32 = np.nextafter(near.astype(np.float32), np.float32(-np.inf))
        far32 = np.nextafter(far.astype(np.float32), np.float32(np.inf))
    smallest = np.nextafter(np.float32(0), np.float32(1))
    return np.maximum(near32, smallest), far32


def _order_key(z: np.ndarray) -> np.ndarray:
    """int64 keys that order like the float32 z (finite, never -0), low 32 bits zero."""
    bits = z.view(np.int32)
    key = bits >> 31
    key &= np.int32(0x7FFFFFFF)
    key ^= bits  # negative floats: magnitude bits flipped, so the int order is the float order
    key = key.astype(np.int64)
    key <<= 32
    return key


_EMPTY = np.iinfo(np.int64).min  # scatter-max identity: a cell no point reached


class Projector:
    """The fast path: heightmaps and point clouds of frames, per-camera tables cached.

    The cell's camera does not move, so the rays and each pixel's depth window into the box
    are computed once per (intrinsics, pose); a frame then costs one float32 window test over
    the image, float32 geometry for the survivors only, and a single scatter-max of a packed
    (z, pixel order) key per cell instead of a sort.
    """

    def __init__(self, grid: HeightmapGrid = HeightmapGrid()):
        self.grid = grid
        self._key = None
        self._rays = None
        self._window = None
        self._positions = None

    def _tables(self, intrinsics, pose: CameraPose):
        key = (intrinsics.width, intrinsics.height, intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy,
               pose.position, pose.quaternion)
        if key != self._key:
            self._rays = np.ascontiguousarray(camera_rays(intrinsics, pose.rotation()))
            self._window = depth_window(self._rays, pose.position, self.grid.workspace)
            self._positions = np.arange(intrinsics.width * intrinsics.height, dtype=np.int64)
            self._key = key
        return self._rays, self._window

    def rays(self, intrinsics, pose: CameraPose) -> np.ndarray:
        return self._tables(intrinsics, pose)[0]

    def points(self, color: np.ndarray, depth: np.ndarray, intrinsics, pose: CameraPose,
               workspace_only: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """World points (M, 3) float32 and colours (M, 3) uint8 of the pixels with valid depth."""
        check_frame(color, depth, intrinsics)
        rays = self.rays(intrinsics, pose)
        d = depth.reshape(-1)
        idx = np.flatnonzero(valid_depth(d))
        dk = d.take(idx)
        t = np.asarray(pose.position, dtype=np.float32)
        xyz = np.empty((idx.size, 3), dtype=np.float32)
        for axis in range(3):
            xyz[:, axis] = dk * rays[axis].take(idx) + t[axis]
        if workspace_only:
            keep = self.grid.workspace.contains_points(xyz)
            idx, xyz = idx[keep], xyz[keep]
        return xyz, color.reshape(-1, 3).take(idx, axis=0)

    def heightmaps(self, color: np.ndarray, depth: np.ndarray, intrinsics,
                   pose: CameraPose) -> tuple[np.ndarray, np.ndarray]:
        """(rows, cols, 3) uint8 colour and (rows, cols) float32 depth heightmaps.

        `color` is RGB uint8 (H, W, 3), `depth` float32 metres (H, W), NaN for no return.
        """
        check_frame(color, depth, intrinsics)
        ws = self.grid.workspace
        rows, cols = self.grid.shape
        (rx, ry, rz), (near, far) = self._tables(intrinsics, pose)
        tx, ty, tz = np.asarray(pose.position, dtype=np.float32)
        d = depth.reshape(-1)

        window = d >= near  # NaN fails both comparisons
        window &= d <= far
        idx = np.flatnonzero(window)
        if idx.size == 0:
            return np.zeros((rows, cols, 3), dtype=np.uint8), np.full((rows, cols), np.nan, dtype=np.float32)

        # Float32 geometry for the survivors, the same operations as the reference.
        dk = d.take(idx)
        x = rx.take(idx)
        x *= dk
        x += tx
        y = ry.take(idx)
        y *= dk
        y += ty
        z = rz.take(idx)
        z *= dk
        z += tz
        keep = (x >= ws.x_min) & (x < ws.x_max) & (y >= ws.y_min) & (y < ws.y_max) & (z >= ws.z_min) & (z < ws.z_max)
        x -= ws.x_min  # now the column coordinate s; x >= x_min (above) makes s >= 0,
        x /= self.grid.resolution  # so truncation below is floor and only s < cols is left
        y -= ws.y_min
        y /= self.grid.resolution
        keep &= (x < cols) & (y < rows)
        with np.errstate(invalid="ignore"):  # rejected points may hold any value; they are masked
            cell = y.astype(np.intp)
            cell *= cols
            cell += x.astype(np.intp)
        np.putmask(cell, ~keep, rows * cols)  # rejected points go to one spare cell

        # One scatter-max of (z, survivor position) packed in int64: the highest point per
        # cell, ties to the later pixel, exactly the reference's stable-sort order.
        key = _order_key(z)
        key |= self._positions[: idx.size]
        best = np.full(rows * cols + 1, _EMPTY)
        np.maximum.at(best, cell, key)
        best = best[:-1]
        winner = best & 0xFFFFFFFF  # an empty cell reads survivor 0 and is blanked after
        empty = np.flatnonzero(best == _EMPTY)  # usually few: blank by index, not by mask

        depth_map = z.take(winner)
        depth_map -= np.float32(ws.z_min)
        depth_map[empty] = np.nan
        color_map = color.reshape(-1, 3).take(idx.take(winner), axis=0)
        color_map[empty] = 0
        return color_map.reshape(rows, cols, 3), depth_map.reshape(rows, cols)
