"""The study's two floors, as pure functions on a depth heightmap: random object grasps
and a scripted heuristic (grasp the highest point, across its blob's principal axis)."""

from __future__ import annotations

import math

import numpy as np

OBJECT_HEIGHT = 0.01  # cells higher than this above the table belong to an object
ROTATIONS = 16


def object_cells(depth: np.ndarray) -> np.ndarray:
    """(N, 2) (row, col) of object cells; NaN (empty) counts as table."""
    return np.argwhere(np.nan_to_num(depth, nan=0.0) > OBJECT_HEIGHT)


def random_grasp(depth: np.ndarray, rng: np.random.Generator) -> tuple[int, int, float]:
    """A random object cell (any cell when none) and one of 16 rotations: (row, col, yaw)."""
    cells = object_cells(depth)
    if len(cells) == 0:
        row, col = int(rng.integers(depth.shape[0])), int(rng.integers(depth.shape[1]))
    else:
        row, col = (int(v) for v in cells[rng.integers(len(cells))])
    return row, col, float(rng.integers(ROTATIONS)) * math.pi / (ROTATIONS / 2)


def heuristic_grasp(depth: np.ndarray, resolution: float, radius: float = 0.03) -> tuple[int, int, float]:
    """The highest cell; the fingers close across the principal axis of the cells around it
    that stand at least half as high (the object's footprint seen from above)."""
    heights = np.nan_to_num(depth, nan=0.0)
    row, col = np.unravel_index(int(np.argmax(heights)), heights.shape)
    top = heights[row, col]
    r = int(math.ceil(radius / resolution))
    r0, c0 = max(0, row - r), max(0, col - r)
    window = heights[r0: row + r + 1, c0: col + r + 1]
    cells = np.argwhere(window >= max(OBJECT_HEIGHT, 0.5 * top)).astype(float)
    yaw = 0.0
    if len(cells) >= 3:
        # Rows are y, columns x: the covariance of (x, y) gives the footprint's long axis.
        xy = cells[:, ::-1] - cells[:, ::-1].mean(axis=0)
        eigenvalues, eigenvectors = np.linalg.eigh(xy.T @ xy)
        major = eigenvectors[:, int(np.argmax(eigenvalues))]
        yaw = math.atan2(major[1], major[0]) + math.pi / 2  # close across the long axis
    return int(row), int(col), yaw
