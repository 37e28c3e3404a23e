"""The straightforward heightmap, kept as the yardstick for the fast path (projection.py).

The classic recipe of the visual pushing-grasping code, written afresh: back-project every
pixel, sort all points by z, drop those outside the workspace, then assign colour and
height by fancy indexing so, cell by cell, the last (highest) point written wins. The sort
is stable, which pins the tie rule: among points of equal z the later pixel (row-major)
is written last and wins. Slow (a full O(N log N) sort per frame) but obviously right.
"""

from __future__ import annotations

import numpy as np

from cell_contract.grid import HeightmapGrid

from .projection import CameraPose, back_project, camera_rays, check_frame, valid_depth


def reference_heightmaps(color: np.ndarray, depth: np.ndarray, intrinsics, pose: CameraPose,
                         grid: HeightmapGrid = HeightmapGrid()) -> tuple[np.ndarray, np.ndarray]:
    """Same contract as Projector.heightmaps; recomputes everything every call."""
    check_frame(color, depth, intrinsics)
    ws = grid.workspace

    points = back_project(depth, camera_rays(intrinsics, pose.rotation()), pose.position)  # (N, 3) float32
    colors = color.reshape(-1, 3)
    valid = valid_depth(depth.reshape(-1))
    points, colors = points[valid], colors[valid]

    order = np.argsort(points[:, 2], kind="stable")
    points, colors = points[order], colors[order]

    inside = ws.contains_points(points)
    points, colors = points[inside], colors[inside]
    row, col = grid.cell_of(points[:, 0], points[:, 1])
    in_grid = grid.in_grid(row, col)  # only bites when the box is not a whole number of cells
    points, colors, row, col = points[in_grid], colors[in_grid], row[in_grid], col[in_grid]

    color_map = np.zeros((*grid.shape, 3), dtype=np.uint8)
    height = np.full(grid.shape, np.nan, dtype=np.float32)
    color_map[row, col] = colors
    height[row, col] = points[:, 2]
    return color_map, height - np.float32(ws.z_min)
