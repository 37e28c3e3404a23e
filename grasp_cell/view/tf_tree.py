"""The TF tree as poses in `world` (pure numpy): what the viewer draws for each frame of /tf and /tf_static."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cell_contract.geometry import quaternion_to_matrix, rotation_to_quaternion


@dataclass(frozen=True)
class FramePose:
    """A frame's pose in the root frame: translation (3,) and quaternion (x, y, z, w)."""

    translation: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]


class FrameTree:
    """Parent links from /tf and /tf_static; `poses()` composes every frame that reaches `root`."""

    def __init__(self, root: str = "world") -> None:
        self.root = root
        self._links: dict[str, tuple[str, np.ndarray]] = {}  # child -> (parent, 4x4 parent_T_child)

    def update(self, parent: str, child: str, translation, quaternion) -> None:
        matrix = np.eye(4)
        matrix[:3, :3] = quaternion_to_matrix(*quaternion)
        matrix[:3, 3] = translation
        self._links[child.lstrip("/")] = (parent.lstrip("/"), matrix)

    @property
    def frames(self) -> list[str]:
        return sorted(self._links)

    def poses(self) -> dict[str, FramePose]:
        """Every frame whose chain of parents ends at the root (a loop or a missing parent leaves it out)."""
        cache: dict[str, np.ndarray | None] = {self.root: np.eye(4)}

        def world_of(frame: str, seen: frozenset) -> np.ndarray | None:
            if frame in cache:
                return cache[frame]
            if frame in seen or frame not in self._links:
                return None
            parent, matrix = self._links[frame]
            above = world_of(parent, seen | {frame})
            cache[frame] = None if above is None else above @ matrix
            return cache[frame]

        poses = {}
        for frame in self._links:
            matrix = world_of(frame, frozenset())
            if matrix is not None:
                poses[frame] = FramePose(tuple(float(v) for v in matrix[:3, 3]),
                                         tuple(float(v) for v in rotation_to_quaternion(matrix[:3, :3])))
        return poses
