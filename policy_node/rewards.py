"""Rewards, change detection and the DQN label, as pure functions.

Rewards (VPG, Zeng et al. 2018; targeted mode from Algorithm 1 of the targeted-shape paper, Reinforcement
Learning for Targeted 3D Object Top-Down Grasping with Emphasis on Selective Shape Manipulation):

- untargeted grasp: 1.0 when an object was lifted, else 0;
- targeted grasp (a target shape is set): +1 when the lifted object has the target shape, -1 when
  another object was lifted, 0 when nothing was;
- push (both modes): 0.5 when the push changed the scene, else 0. A push never lifts anything, so the
  targeted +1/-1 does not apply to it.
- a rejected command (not executed) earns 0 and has no future term.

Change: the depth heightmap moved by more than `change_height_m` (0.01 m) on more than
`change_min_cells` (300) cells. Cells that are NaN (empty) in either heightmap are not counted, and
neither are jumps above `change_outlier_m` (0.3 m: sensor junk, as VPG does). A successful grasp
always counts as a change.

Label: y = r + gamma * max_a' Q(s', a'), with no future term (y = r) when nothing changed, when the
scene was reset after the action (s' is a new scene, not a consequence of a) or when the command was
rejected.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class RewardConfig:
    grasp_reward: float = 1.0
    push_reward: float = 0.5
    target_reward: float = 1.0  # targeted mode: the target shape was lifted
    wrong_object_reward: float = -1.0  # targeted mode: another object was lifted
    change_height_m: float = 0.01
    change_min_cells: int = 300
    change_outlier_m: float = 0.3

    def to_dict(self) -> dict:
        return asdict(self)


def changed_cells(depth_before: np.ndarray, depth_after: np.ndarray, cfg: RewardConfig = RewardConfig()) -> int:
    """Number of cells whose height changed by more than cfg.change_height_m (NaN-safe)."""
    before, after = np.asarray(depth_before, dtype=np.float32), np.asarray(depth_after, dtype=np.float32)
    if before.shape != after.shape:
        raise ValueError(f"depth heightmaps differ in shape: {before.shape} vs {after.shape}")
    with np.errstate(invalid="ignore"):
        diff = np.abs(after - before)
        counted = np.isfinite(diff) & (diff > cfg.change_height_m) & (diff <= cfg.change_outlier_m)
    return int(np.count_nonzero(counted))


def change_detected(depth_before: np.ndarray, depth_after: np.ndarray, cfg: RewardConfig = RewardConfig()) -> bool:
    """True when more than cfg.change_min_cells cells changed height by more than cfg.change_height_m."""
    return changed_cells(depth_before, depth_after, cfg) > cfg.change_min_cells


@dataclass(frozen=True)
class RewardResult:
    reward: float
    changed: bool  # the scene changed (drives the future term)
    future: bool  # whether the label gets gamma * max Q(s')


def compute_reward(primitive: str, executed: bool, success: bool, changed: bool, targeted: bool = False,
                   target_hit: bool = False, scene_reset: bool = False,
                   cfg: RewardConfig = RewardConfig()) -> RewardResult:
    """Reward of one primitive from its outcome and the change detected between s and s'.

    `success` is the outcome's success (grasp: an object was lifted); `changed` comes from
    `change_detected(s.depth, s'.depth)`.
    """
    if primitive not in ("grasp", "push"):
        raise ValueError(f"unknown primitive {primitive!r}")
    if not executed:
        return RewardResult(0.0, False, False)
    if primitive == "grasp":
        changed = changed or success
        if not success:
            reward = 0.0
        elif targeted:
            reward = cfg.target_reward if target_hit else cfg.wrong_object_reward
        else:
            reward = cfg.grasp_reward
    else:
        reward = cfg.push_reward if changed else 0.0
    return RewardResult(float(reward), bool(changed), bool(changed and not scene_reset))


def label(reward: float, next_value: float, gamma: float, future: bool) -> float:
    """DQN target y = r + gamma * max Q(s') when `future`, else r."""
    if not future:
        return float(reward)
    if not np.isfinite(next_value):
        raise ValueError(f"max Q(s') must be finite, got {next_value}")
    return float(reward + gamma * next_value)
