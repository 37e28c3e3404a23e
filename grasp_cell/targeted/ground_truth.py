"""The sim's ground truth in heightmap form: which object each heightmap cell shows.

Top layer (it needs both the sim core and the heightmap projection): a labelled frame is projected
exactly like the colour image, so each cell carries the object id of the very point the colour and
depth heightmaps kept (the highest one). The shape identifier trains and is scored on these labels,
and the Gymnasium env builds its ground-truth target masks from them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cell_contract.grid import HeightmapGrid
from grasp_sim_node.cell import GraspCell
from heightmap_node.projection import CameraPose, Projector

NO_OBJECT = -1


@dataclass(frozen=True)
class LabelledHeightmaps:
    color: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32 metres above z_min, NaN = empty
    object_ids: np.ndarray  # (H, W) int32, NO_OBJECT where the cell shows no object
    shapes: dict[int, str]  # object id -> shape name

    def shape_mask(self, shape: str) -> np.ndarray:
        """(H, W) bool: the cells that show an object of `shape`."""
        ids = [i for i, s in self.shapes.items() if s == shape]
        return np.isin(self.object_ids, ids)


def encode_ids(object_ids: np.ndarray) -> np.ndarray:
    """int32 ids (-1 = none) as an RGB image of id + 1 in 24 bits, so they project like colour."""
    code = (object_ids.astype(np.int64) + 1).astype(np.uint32)
    return np.stack([(code >> shift) & 0xFF for shift in (0, 8, 16)], axis=-1).astype(np.uint8)


def decode_ids(image: np.ndarray) -> np.ndarray:
    code = image[..., 0].astype(np.int64) | (image[..., 1].astype(np.int64) << 8) | (image[..., 2].astype(np.int64) << 16)
    return (code - 1).astype(np.int32)


def labelled_heightmaps(cell: GraspCell, projector: Projector | None = None,
                        grid: HeightmapGrid = HeightmapGrid()) -> LabelledHeightmaps:
    """Render the cell's camera and project colour, depth and object ids into heightmaps."""
    projector = projector or Projector(grid)
    rgb, depth, object_ids = cell.render_labelled()
    position, quaternion = cell.camera.pose
    pose = CameraPose.from_arrays(position, quaternion)
    intrinsics = cell.camera.intrinsics
    color_hm, depth_hm = projector.heightmaps(rgb, depth, intrinsics, pose)
    ids_hm, _ = projector.heightmaps(encode_ids(object_ids), depth, intrinsics, pose)
    ids = decode_ids(ids_hm)
    ids[~np.isfinite(depth_hm)] = NO_OBJECT
    return LabelledHeightmaps(color_hm, depth_hm, ids, cell.shape_of())
