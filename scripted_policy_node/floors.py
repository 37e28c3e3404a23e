"""The floors and the ceiling, as pure functions: random object grasps and a scripted heuristic
(grasp the highest point, across its blob's principal axis) on a depth heightmap, and the oracle on
the ground-truth object boxes (the top object at its centre, across its narrowest side), and a colour-only
targeted policy (the object nearest the target shape's own colour, grasped as the oracle grasps)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cell_contract.geometry import quaternion_to_matrix
from cell_contract.grid import Workspace

GRASP_DEPTH = 0.02  # the sim's grasp point goes this far below a grasp command's z (msgs_doc/grasp_sim_node.md)
OBJECT_HEIGHT = 0.01  # cells higher than this above the table belong to an object
ROTATIONS = 16
EDGE_MARGIN = 0.004  # a grasp point clamped into the workspace stays this far inside its edges (m)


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
    # no wider than the map: a grid of absurdly small cells would otherwise ask for a window of ~1e28 cells
    r = min(int(math.ceil(radius / resolution)), max(heights.shape))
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


@dataclass(frozen=True)
class ObjectBox:
    """One object as the scene markers give it: its bounding box centre in `world`, orientation
    (x, y, z, w) and size along its own axes (m)."""

    centre: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]
    size: tuple[float, float, float]

    def corners(self) -> np.ndarray:
        """(8, 3) world corners of the box."""
        half = np.asarray(self.size, dtype=float) / 2
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
        return (signs * half) @ quaternion_to_matrix(*self.quaternion).T + np.asarray(self.centre, dtype=float)


def narrowest_closing_yaw(box: ObjectBox, steps: int = 180) -> tuple[float, float]:
    """(yaw, width): the horizontal direction across which the box's footprint is narrowest, and
    that width (the box's corners projected, directions 1 deg apart; yaw in [0, pi))."""
    xy = box.corners()[:, :2]
    yaws = np.arange(steps) * (math.pi / steps)
    projected = xy @ np.stack([np.cos(yaws), np.sin(yaws)])  # (8, steps)
    widths = projected.max(axis=0) - projected.min(axis=0)
    best = int(np.argmin(widths))
    return float(yaws[best]), float(widths[best])


def oracle_grasp(boxes: list[ObjectBox], ids: list[int] | None = None, failed_on: set[int] = frozenset(),
                 workspace: Workspace | None = None) -> tuple[float, float, float, float, int] | None:
    """Ground truth: the top (highest) object, at its box centre, closing across its narrowest
    horizontal side; (x, y, z, yaw, object id) in `world`, None when there is no object.

    Objects in `failed_on` (ids it failed on since its last success) go after every other one: the
    rule is deterministic, and without this one object it cannot take (an upturned arch, whose box
    centre is hollow) would take every grasp of the scene. The grasp point is clamped into `workspace`
    (see box_grasp)."""
    tops = [float(b.corners()[:, 2].max()) for b in boxes]
    return _best_grasp(boxes, ids, failed_on, tops, workspace)


def colour_grasp(boxes: list[ObjectBox], colours: list[tuple[float, float, float]],
                 target_colour: tuple[float, float, float], ids: list[int] | None = None,
                 failed_on: set[int] = frozenset(),
                 workspace: Workspace | None = None) -> tuple[float, float, float, float, int] | None:
    """A colour-only policy: the object whose colour (RGB) is nearest the target's, grasped as the oracle
    grasps (box centre, across its narrowest side); (x, y, z, yaw, object id), None when there is no object.

    What a policy that learned "the cube is red" does: with the shapes' own colours it finds the target,
    with random colours it picks by a cue that says nothing about shape. Objects in `failed_on` go last."""
    if not boxes:
        return None
    distance = np.linalg.norm(np.asarray(colours, float)[:, :3] - np.asarray(target_colour, float)[:3], axis=1)
    return _best_grasp(boxes, ids, failed_on, [-float(d) for d in distance], workspace)


def _best_grasp(boxes: list[ObjectBox], ids: list[int] | None, failed_on: set[int], scores: list[float],
                workspace: Workspace | None) -> tuple[float, float, float, float, int] | None:
    """box_grasp of the highest-scoring object (the first on a tie) and its id; those in `failed_on` after
    every other one."""
    if not boxes:
        return None
    ids = list(range(len(boxes))) if ids is None else list(ids)
    best = max(range(len(boxes)), key=lambda i: (ids[i] not in failed_on, scores[i]))
    return (*box_grasp(boxes[best], workspace), ids[best])


def box_grasp(box: ObjectBox, workspace: Workspace | None = None) -> tuple[float, float, float, float]:
    """(x, y, z, yaw) in `world` that grasps `box` at its centre, closing across its narrowest side.

    With a `workspace`, x and y are clamped to EDGE_MARGIN inside it: the sim keeps an object while its
    origin is in the workspace, so a box centre can lie just outside, where the sim rejects the grasp.
    A rejected command is no action (no failed action either), so the scene would never reset and the
    same grasp would be asked for without end; a clamped grasp is an action, made or failed."""
    yaw, _ = narrowest_closing_yaw(box)
    x, y, z = box.centre
    if workspace is not None:
        x = min(max(x, workspace.x_min + EDGE_MARGIN), workspace.x_max - EDGE_MARGIN)
        y = min(max(y, workspace.y_min + EDGE_MARGIN), workspace.y_max - EDGE_MARGIN)
    top = float(box.corners()[:, 2].max())
    # The sim grasps GRASP_DEPTH below the commanded z: aim the fingertips at the box centre's
    # height (never above its top), so the pads close around the middle of a tilted object rather
    # than on the slope of its upper edge.
    return float(x), float(y), min(top, float(z) + GRASP_DEPTH), yaw
