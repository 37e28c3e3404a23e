"""What an executor may execute, free of ROS: the safety limits a candidate is checked against, the choice of the
first candidate within them, and the back-off between failed requests.

A real cell's executor owns its safety: the policy ranks pixels of its heightmap grid and knows nothing of the
arm's reach, fixtures or a gripper that must not dive below the table. So every candidate is checked here, in the
executor, before anything moves: the primitive is one the cell allows, the pose is in the world frame, finite,
yaw about +z alone (a top-down primitive), and its position lies in the executor's workspace box with z no higher
than `max_height`. A candidate that fails is skipped for the next one, with the reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from cell_contract.geometry import quaternion_problem
from cell_contract.grid import Workspace
from cell_contract.names import PRIMITIVES, WORLD_FRAME

TILT_TOLERANCE = 1e-3  # |qx|, |qy| of a yaw-only quaternion (the policy's are exactly 0)


@dataclass(frozen=True)
class SafetyLimits:
    box: Workspace  # positions a primitive may be commanded at (half-open, metres in world_frame)
    max_height: float  # the highest z a primitive may be commanded at (metres in world_frame)
    primitives: tuple[str, ...] = PRIMITIVES  # the primitives the cell may execute
    world_frame: str = WORLD_FRAME

    def __post_init__(self) -> None:
        unknown = sorted(set(self.primitives) - set(PRIMITIVES))
        if unknown or not self.primitives:
            raise ValueError(f"allowed primitives {list(self.primitives)}: expected a non-empty subset of "
                             f"{list(PRIMITIVES)}")
        if not math.isfinite(self.max_height):
            raise ValueError(f"max_height {self.max_height} is not finite")


@dataclass(frozen=True)
class Pose:
    """A candidate's command as the service gives it: primitive, frame, position, quaternion."""

    primitive: str
    frame_id: str
    x: float
    y: float
    z: float
    quaternion: tuple[float, float, float, float]


def refusal(pose: Pose, limits: SafetyLimits) -> str | None:
    """Why the cell must not execute `pose` (None: it may)."""
    if pose.primitive not in limits.primitives:
        return f"primitive {pose.primitive!r} is not allowed here (allowed: {', '.join(limits.primitives)})"
    if pose.frame_id != limits.world_frame:
        return f"frame_id {pose.frame_id!r} is not {limits.world_frame!r}"
    if not all(math.isfinite(v) for v in (pose.x, pose.y, pose.z)):
        return f"position ({pose.x}, {pose.y}, {pose.z}) is not finite"
    problem = quaternion_problem(*pose.quaternion)
    if problem:
        return problem
    qx, qy, _, _ = pose.quaternion
    if abs(qx) > TILT_TOLERANCE or abs(qy) > TILT_TOLERANCE:
        return f"orientation is tilted (qx {qx:.4f}, qy {qy:.4f}): only a yaw about +z is executed"
    if not limits.box.contains(pose.x, pose.y, pose.z):
        b = limits.box
        return (f"position ({pose.x:.3f}, {pose.y:.3f}, {pose.z:.3f}) is outside the workspace box "
                f"x [{b.x_min}, {b.x_max}), y [{b.y_min}, {b.y_max}), z [{b.z_min}, {b.z_max})")
    if pose.z > limits.max_height:
        return f"z {pose.z:.3f} is above max_height {limits.max_height}"
    return None


def first_allowed(poses, limits: SafetyLimits) -> tuple[int | None, list[tuple[int, str]]]:
    """(the index of the first pose within the limits or None, [(index, reason)] of those skipped before it)."""
    skipped = []
    for index, pose in enumerate(poses):
        reason = refusal(pose, limits)
        if reason is None:
            return index, skipped
        skipped.append((index, reason))
    return None, skipped


class Backoff:
    """Delays between failed tries: `initial_s`, doubled each failure up to `max_s`; a success starts again."""

    def __init__(self, initial_s: float, max_s: float) -> None:
        if not 0 < initial_s <= max_s:
            raise ValueError(f"back-off {initial_s} s to {max_s} s: expected 0 < initial <= max")
        self.initial_s, self.max_s = initial_s, max_s
        self.failures = 0

    def next_delay(self) -> float:
        delay = min(self.max_s, self.initial_s * 2 ** self.failures)
        self.failures += 1
        return delay

    def reset(self) -> None:
        self.failures = 0
