"""Gymnasium environments of the grasping cell (pure core: PyBullet, numpy; no DDS, no rclpy).

Importing this package registers `GraspCell-v0`, so `gymnasium.make("GraspCell-v0", **options)` works.
"""

from __future__ import annotations

import gymnasium

from .grasp_cell_env import ENV_ID, GraspCellEnv

if ENV_ID not in gymnasium.registry:  # importing twice (or reloading) must not re-register
    # No TimeLimit wrapper: the env truncates its own episodes after `max_actions`.
    gymnasium.register(id=ENV_ID, entry_point="grasp_cell.envs.grasp_cell_env:GraspCellEnv")

__all__ = ["ENV_ID", "GraspCellEnv"]
