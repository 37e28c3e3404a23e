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
