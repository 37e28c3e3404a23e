"""The workspace box and the heightmap grid convention, as pure functions on arrays.

Row r <-> y, column c <-> x; row 0 at y_min, column 0 at x_min; the centre of cell
(r, c) is (x_min + (c + 1/2) res, y_min + (r + 1/2) res). Intervals are half-open:
[min, max). Depth heightmaps store z - z_min.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Workspace:
    """Axis-aligned box in `world`, metres, half-open on every axis."""

    x_min: float = 0.276
    x_max: float = 0.724
    y_min: float = -0.224
    y_max: float = 0.224
    z_min: float = -0.0001
    z_max: float = 0.4

    def __post_init__(self) -> None:
        values = (self.x_min, self.x_max, self.y_min, self.y_max, self.z_min, self.z_max)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"workspace bounds must be finite: {values}")
        if not (self.x_min < self.x_max and self.y_min < self.y_max and self.z_min < self.z_max):
            raise ValueError(f"workspace bounds must satisfy min < max: {values}")

    def contains(self, x: float, y: float, z: float | None = None) -> bool:
        inside = self.x_min <= x < self.x_max and self.y_min <= y < self.y_max
        if z is not None:
            inside = inside and self.z_min <= z < self.z_max
        return bool(inside)

    def contains_points(self, xyz: np.ndarray) -> np.ndarray:
        """Boolean mask of the (N, 3) points inside the box (all three axes)."""
        x, y, z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
        return (
            (x >= self.x_min) & (x < self.x_max)
            & (y >= self.y_min) & (y < self.y_max)
            & (z >= self.z_min) & (z < self.z_max)
        )

    @property
    def center(self) -> tuple[float, float]:
        return (0.5 * (self.x_min + self.x_max), 0.5 * (self.y_min + self.y_max))


@dataclass(frozen=True)
class HeightmapGrid:
    """A workspace sampled at `resolution` metres per cell."""

    workspace: Workspace = Workspace()
    resolution: float = 0.002

    def __post_init__(self) -> None:
        if not (math.isfinite(self.resolution) and self.resolution > 0):
            raise ValueError(f"resolution must be positive, got {self.resolution}")

    @property
    def width(self) -> int:
        """Number of columns (along x)."""
        return int(round((self.workspace.x_max - self.workspace.x_min) / self.resolution))

    @property
    def height(self) -> int:
        """Number of rows (along y)."""
        return int(round((self.workspace.y_max - self.workspace.y_min) / self.resolution))

    @property
    def shape(self) -> tuple[int, int]:
        return (self.height, self.width)

    def cell_center(self, row, col):
        """World (x, y) of cell centres; works on scalars or arrays."""
        x = self.workspace.x_min + (np.asarray(col) + 0.5) * self.resolution
        y = self.workspace.y_min + (np.asarray(row) + 0.5) * self.resolution
        return x, y

    def cell_of(self, x, y):
        """(row, col) of the cell holding world (x, y); may fall outside the grid."""
        col = np.floor((np.asarray(x) - self.workspace.x_min) / self.resolution).astype(np.int64)
        row = np.floor((np.asarray(y) - self.workspace.y_min) / self.resolution).astype(np.int64)
        return row, col

    def in_grid(self, row, col):
        row, col = np.asarray(row), np.asarray(col)
        return (row >= 0) & (row < self.height) & (col >= 0) & (col < self.width)
