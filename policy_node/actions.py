"""Actions <-> world poses, as small pure functions (no hidden state).

An action is (primitive, rotation, row, col) on the heightmap grid of `cell_contract.grid`:

- row r <-> world y, column c <-> world x; the pose is the centre of cell (r, c), i.e.
  x = x_min + (c + 1/2) res, y = y_min + (r + 1/2) res (`HeightmapGrid.cell_center`);
- z = the depth heightmap's height at (r, c) + z_min (an empty, NaN cell counts as the table, 0);
- rotation index i means gripper yaw = i * 2 pi / num_rotations about +z in `world` (for the default
  16 rotations: i * pi / 8, 22.5 degree steps), measured from +x towards +y. For a grasp the yaw is the
  closing direction of the fingers, for a push the direction of travel (docs/architecture.md, topics table).
  Published yaws are wrapped to (-pi, pi].

Because x grows with the column and y with the row, a rotation by +yaw in world is the same matrix
[[cos, -sin], [sin, cos]] applied to (col, row) pixel offsets. (In an image viewer, which draws row 0 at
the top, a +yaw world rotation therefore looks clockwise.)
"""

from __future__ import annotations

import math

import numpy as np

from cell_contract.grid import HeightmapGrid
from cell_contract.names import PRIMITIVES

NUM_ROTATIONS = 16
GRASP = PRIMITIVES.index("grasp")  # 0: channel 0 of every Q tensor
PUSH = PRIMITIVES.index("push")  # 1


def primitive_index(name: str) -> int:
    if name not in PRIMITIVES:
        raise ValueError(f"unknown primitive {name!r} (expected one of {PRIMITIVES})")
    return PRIMITIVES.index(name)


def rotation_angle(rotation: int, num_rotations: int = NUM_ROTATIONS) -> float:
    """Unwrapped yaw of rotation index `rotation`: rotation * 2 pi / num_rotations, in [0, 2 pi)."""
    return (int(rotation) % num_rotations) * 2.0 * math.pi / num_rotations


def wrap_angle(angle: float) -> float:
    """Wrap to (-pi, pi]."""
    wrapped = math.remainder(angle, 2.0 * math.pi)  # [-pi, pi]
    return math.pi if wrapped == -math.pi else wrapped


def rotation_yaw(rotation: int, num_rotations: int = NUM_ROTATIONS) -> float:
    """Yaw about +z of rotation index `rotation`, wrapped to (-pi, pi]."""
    return wrap_angle(rotation_angle(rotation, num_rotations))


def yaw_to_rotation(yaw: float, num_rotations: int = NUM_ROTATIONS) -> int:
    """The rotation index nearest to `yaw` (radians, any range)."""
    step = 2.0 * math.pi / num_rotations
    return int(round(yaw / step)) % num_rotations


def symmetric_rotation(rotation: int, num_rotations: int = NUM_ROTATIONS) -> int:
    """The rotation half a turn away: a parallel-jaw grasp at yaw and at yaw + pi is the same grasp."""
    return (int(rotation) + num_rotations // 2) % num_rotations


def height_at(depth_heightmap: np.ndarray, row: int, col: int) -> float:
    """Height above z_min at (row, col); NaN (empty cell) counts as 0, the table."""
    value = float(depth_heightmap[row, col])
    return value if math.isfinite(value) else 0.0


def action_pose(grid: HeightmapGrid, rotation: int, row: int, col: int, depth_heightmap: np.ndarray,
                num_rotations: int = NUM_ROTATIONS) -> tuple[float, float, float, float]:
    """World (x, y, z, yaw) of the action at heightmap cell (row, col) and rotation index `rotation`."""
    if not bool(grid.in_grid(row, col)):
        raise ValueError(f"cell ({row}, {col}) is outside the {grid.height}x{grid.width} grid")
    x, y = grid.cell_center(row, col)
    z = height_at(depth_heightmap, row, col) + grid.workspace.z_min
    return float(x), float(y), float(z), rotation_yaw(rotation, num_rotations)
