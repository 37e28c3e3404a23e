"""Heightmap pairs the node tests send where a heightmap_node would: a table with one round block."""

import numpy as np

from cell_contract.grid import HeightmapGrid


def one_block(grid: HeightmapGrid, centre=(10, 12), radius=4):
    """(colour, depth) heightmaps of `grid`: the table (no height, NaN) and one 4 cm block of `radius` cells at
    `centre` (row, col)."""
    rr, cc = np.mgrid[0:grid.height, 0:grid.width]
    block = (rr - centre[0]) ** 2 + (cc - centre[1]) ** 2 <= radius ** 2
    color = np.full(grid.shape + (3,), (120, 110, 100), np.uint8)
    color[block] = (200, 60, 40)
    depth = np.full(grid.shape, np.nan, np.float32)
    depth[block] = 0.04
    return color, depth
