"""A picture of a Q map for /policy/q_map (pure numpy + OpenCV)."""

from __future__ import annotations

import math

import cv2
import numpy as np


def q_map_picture(q: np.ndarray, row: int, col: int, yaw: float, arrow_cells: int = 20) -> np.ndarray:
    """(H, W, 3) uint8 RGB: q (H, W) in the JET colour map (blue = its minimum, red = its maximum),
    the chosen cell circled in white and a white arrow along the action's yaw.

    Laid out like the heightmaps: row r = y, column c = x, row 0 at y_min (so, drawn with row 0 at the
    top, +y points down and a positive yaw turns clockwise).
    """
    q = np.nan_to_num(np.asarray(q, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    low, high = float(q.min()), float(q.max())
    scaled = np.zeros(q.shape, np.uint8) if high <= low else ((q - low) / (high - low) * 255).astype(np.uint8)
    picture = np.ascontiguousarray(cv2.applyColorMap(scaled, cv2.COLORMAP_JET)[:, :, ::-1])
    centre = (int(col), int(row))
    tip = (int(round(col + arrow_cells * math.cos(yaw))), int(round(row + arrow_cells * math.sin(yaw))))
    cv2.circle(picture, centre, 4, (255, 255, 255), 1)
    cv2.arrowedLine(picture, centre, tip, (255, 255, 255), 1, tipLength=0.3)
    return picture


def q_map_layers(q_maps: np.ndarray, primitive_index: int, rotation: int) -> np.ndarray:
    """(H, W, 3) float32 for /policy/q_maps from the decision's (P, R, H, W) Q maps: each of the first two
    primitives at its best rotation per cell (the max over rotations), then the chosen primitive at the chosen
    rotation. A head that was not computed (-inf: a grasp-only policy's push) is NaN."""
    q = np.asarray(q_maps, dtype=np.float32)
    if q.ndim != 4 or q.shape[0] < 2 or not (0 <= primitive_index < q.shape[0] and 0 <= rotation < q.shape[1]):
        raise ValueError(f"Q maps of shape {q.shape} have no primitive {primitive_index} at rotation {rotation}")
    layers = np.stack([q[0].max(axis=0), q[1].max(axis=0), q[primitive_index, rotation]], axis=-1)
    layers[~np.isfinite(layers)] = np.nan
    return layers
