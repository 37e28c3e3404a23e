"""`GraspCell-v0`: the grasping cell as a Gymnasium env, for Stable-Baselines3 and the pixel-wise DQN.

The pure cores only (no DDS, no rclpy): the PyBullet cell (`grasp_sim_node.cell`), the heightmap
projection (`heightmap_node.projection`) and the node's reward code (`policy_node.rewards`), so a reward
here is exactly the reward policy_node computes.

Episode: `reset()` drops a fresh scene (`num_objects` objects of `object_set`; in targeted mode at
least one has the target shape). Each step executes one primitive (one attempt). The episode
terminates when a grasp lifts an object (any object: in targeted mode a wrong one ends it with -1) or
when the cell had to reset the scene (e.g. a push cleared the workspace); it is truncated after
`max_actions` attempts without a lift. `success` = the target (targeted) or any object (untargeted)
was lifted.

Actions (`action_type`):

- "discrete": Discrete(len(primitives) * num_rotations * grid_size**2); index ->
  (primitive, rotation, grid row, grid column) in C order. The workspace is cut into grid_size x
  grid_size coarse cells (row <-> y, column <-> x, as the heightmap grid); the primitive acts at the
  coarse cell's centre. Rotation k: grasp yaw = k pi / num_rotations (a parallel-jaw grasp is symmetric
  under yaw + pi, so half a turn covers all grasps); push yaw = k 2 pi / num_rotations (direction matters).
- "continuous": Box(-1, 1, (3,)) = (x, y, yaw) offsets from the workspace centre, as in the shape
  report: x = cx + a0 * half width, y = cy + a1 * half depth, yaw = a2 * pi / 2; always a grasp.

The command height z is the highest surface of the depth heightmap within +-height_window_m of the
point (the table when nothing is there), so the fingers never plunge into the object under them.

Observation: (S, S, C) uint8, channel-last (SB3 CnnPolicy transposes it itself): colour heightmap RGB,
depth heightmap (height clipped to [0, depth_range_m], scaled to 0..255, empty cells 0), and, with
`target_mask` != "none", the target mask (0..255, the fraction of target cells under each pixel).
S = observation_size (64 for SB3, 224 = the full grid for the pixel DQN). The full-resolution float
heightmaps and mask ride along in `info` ("heightmap_color", "heightmap_depth" with empty cells 0 and
"heightmap_empty" marking them, "target_mask"); `frame_from_info(info)` turns them back into the node's
form (NaN = empty).

Reward (`policy_node.rewards.compute_reward`): "grasp" = 1 for any lift; "targeted" = +1 target
shape lifted, -1 another object lifted, 0 nothing lifted; push 0.5 when the depth changed.
"""

from __future__ import annotations

import importlib
import importlib.util
import math
from dataclasses import dataclass, replace

import cv2
import gymnasium
import numpy as np
from gymnasium import spaces

from cell_contract.grid import HeightmapGrid
from cell_contract.names import PRIMITIVES
from cell_contract.shapes import SHAPES
from grasp_cell.targeted.ground_truth import labelled_heightmaps
from grasp_sim_node.cell import CellConfig, GraspCell
from heightmap_node.projection import CameraPose, Projector
from policy_node.rewards import RewardConfig, change_detected, compute_reward

ENV_ID = "GraspCell-v0"
ACTION_TYPES = ("discrete", "continuous")
REWARD_MODES = ("grasp", "targeted")
IDENTIFIER_PREFIX = "identifier:"
IDENTIFIER_MODULE = "policy_node.shape_identifier"
HEIGHTMAP_RESOLUTION_M = 0.002  # docs/architecture.md: 2 mm cells, 224 x 224 over the default workspace
# The env resets the scene every episode; the cell's own "stuck" reset (consecutive failed grasps)
# would only cut episodes short, so it is set out of reach.
NEVER_STUCK = 1_000_000


class _TimedCell(GraspCell):
    """The cell, remembering the sim time just before each scene reset.

    A primitive that empties the target set makes the cell drop a new scene before returning; the
    episode's time to grasp must stop when the lift settled, not after the new scene settled.
    """

    time_before_reset: float | None = None

    def reset_scene(self) -> None:
        self.time_before_reset = self.sim_time
        super().reset_scene()


@dataclass(frozen=True)
class HeightmapFrame:
    """One sensed state at full grid resolution."""

    color: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32 metres above z_min, NaN = empty
    target_mask: np.ndarray | None  # (H, W) bool, or None when the env has no target mask


def frame_from_info(info: dict) -> HeightmapFrame:
    """The full-resolution heightmaps of a reset or step info, empty cells NaN again (as the node sees them)."""
    depth = np.where(info["heightmap_empty"], np.float32(np.nan), info["heightmap_depth"]).astype(np.float32)
    return HeightmapFrame(info["heightmap_color"], depth, info["target_mask"])


def load_target_identifier(path: str):
    """The other half of targeted mode: `policy_node.shape_identifier.load_identifier(path)`."""
    if importlib.util.find_spec(IDENTIFIER_MODULE) is None:
        raise ValueError(f"target_mask='{IDENTIFIER_PREFIX}{path}' needs {IDENTIFIER_MODULE} (load_identifier), "
                         "which this install does not have; use target_mask='truth' for ground-truth masks")
    module = importlib.import_module(IDENTIFIER_MODULE)
    return module.load_identifier(path)


class GraspCellEnv(gymnasium.Env):
    """The grasping cell, one primitive per step. See the module docstring for spaces and episodes."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    @property
    def target_shape(self) -> str:
        """The target in force: the cell's (it draws one per scene when retargeting), '' untargeted."""
        if not self.targeted:
            return ""
        return self.cell.target_shape if self.cell is not None else self._fixed_target

    def __init__(
        self,
        action_type: str = "discrete",
        observation_size: int = 64,  # S of the (S, S, C) observation
        target_mask: str = "none",  # "none" | "truth" (sim ground truth) | "identifier:<path>"
        reward: str = "grasp",  # "grasp" | "targeted"
        target_shape: str = "cube",  # the shape that earns +1 (reward="targeted")
        retarget_each_scene: bool = False,  # targeted: each new scene (episode reset) draws its own target
        object_set: str = "blocks",  # one of cell_contract.shapes.OBJECT_SETS
        num_objects: int = 8,
        random_colours: bool = False,  # every object a random colour, so colour says nothing about shape
        max_actions: int = 5,  # attempts per episode before truncation
        grid_size: int = 16,  # discrete: coarse cells per side
        num_rotations: int = 8,  # discrete: gripper angles
        primitives: tuple[str, ...] = ("grasp",),  # discrete: which primitives the action picks from
        depth_range_m: float = 0.15,  # observation depth channel: this height maps to 255
        height_window_m: float = 0.01,  # z = highest surface within +- this of the command point
        cell_config: CellConfig | None = None,  # base config (workspace, camera, ...); the options above win
        render_mode: str | None = None,
    ) -> None:
        super().__init__()
        if action_type not in ACTION_TYPES:
            raise ValueError(f"action_type must be one of {ACTION_TYPES}, got {action_type!r}")
        if reward not in REWARD_MODES:
            raise ValueError(f"reward must be one of {REWARD_MODES}, got {reward!r}")
        if reward == "targeted" and target_shape not in SHAPES:
            raise ValueError(f"target_shape must be one of {SHAPES}, got {target_shape!r}")
        primitives = tuple(primitives)
        if not primitives or len(set(primitives)) != len(primitives) or not set(primitives) <= set(PRIMITIVES):
            raise ValueError(f"primitives must be distinct names from {PRIMITIVES}, got {primitives!r}")
        if action_type == "continuous" and primitives != ("grasp",):
            raise ValueError("action_type='continuous' only grasps (x, y, yaw); use primitives=('grasp',)")
        if not (target_mask in ("none", "truth") or target_mask.startswith(IDENTIFIER_PREFIX)):
            raise ValueError(f"target_mask must be 'none', 'truth' or '{IDENTIFIER_PREFIX}<path>', got {target_mask!r}")
        if target_mask != "none" and reward != "targeted":
            raise ValueError("a target mask needs reward='targeted' (it marks the target shape's cells)")
        if observation_size < 8 or max_actions < 1 or grid_size < 1 or num_rotations < 1:
            raise ValueError("need observation_size >= 8, max_actions >= 1, grid_size >= 1, num_rotations >= 1")
        if not (depth_range_m > 0 and height_window_m >= 0):
            raise ValueError("need depth_range_m > 0 and height_window_m >= 0")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}")

        self.action_type = action_type
        self.observation_size = int(observation_size)
        self.target_mask_mode = target_mask
        self.reward_mode = reward
        self.targeted = reward == "targeted"
        self._fixed_target = target_shape if self.targeted else ""
        self.max_actions = int(max_actions)
        self.grid_size = int(grid_size)
        self.num_rotations = int(num_rotations)
        self.primitives = primitives
        self.depth_range_m = float(depth_range_m)
        self.height_window_m = float(height_window_m)
        self.render_mode = render_mode
        self.reward_config = RewardConfig()

        base = cell_config or CellConfig()
        self.cell_config = replace(base, object_set=object_set, num_objects=num_objects,
                                   random_colours=bool(random_colours or base.random_colours),
                                   target_shape=self._fixed_target, max_failures=NEVER_STUCK,
                                   retarget_each_scene=bool(retarget_each_scene))
        self.grid = HeightmapGrid(self.cell_config.workspace, HEIGHTMAP_RESOLUTION_M)
        self.projector = Projector(self.grid)
        self.identifier = (load_target_identifier(target_mask[len(IDENTIFIER_PREFIX):])
                           if target_mask.startswith(IDENTIFIER_PREFIX) else None)

        channels = 4 + (target_mask != "none")
        self.observation_space = spaces.Box(0, 255, (self.observation_size, self.observation_size, channels), np.uint8)
        if action_type == "discrete":
            self.action_shape = (len(primitives), self.num_rotations, self.grid_size, self.grid_size)
            self.action_space = spaces.Discrete(int(np.prod(self.action_shape)))
        else:
            self.action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)

        self.cell: _TimedCell | None = None
        self._frame: HeightmapFrame | None = None
        self._scene_is_fresh = False  # the cell dropped a new scene after the last primitive
        self._episode_start_sim = 0.0
        self._actions = 0
        self._episode_over = True
        self.last_outcome = None  # the cell's Outcome of the last step (for a driver with its own loop)

    # -- gymnasium API ---------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if self.cell is None or seed is not None:
            # A seeded reset rebuilds the world (about 0.5 s): a fresh PyBullet client is what makes the
            # same seed give bit-identical scenes, whatever ran before.
            self._close_cell()
            cell_seed = int(self.np_random.integers(2**31 - 1))
            self.cell = _TimedCell(replace(self.cell_config, seed=cell_seed))
        elif not self._scene_is_fresh:
            self.cell.reset_scene()
        # else: the cell already dropped a new, untouched scene after the last primitive; use it.
        self._scene_is_fresh = False
        self._episode_start_sim = self.cell.sim_time
        self._actions = 0
        self._episode_over = False
        self._frame = self._sense()
        return self._observation(self._frame), self._reset_info(self._frame)

    def step(self, action):
        primitive, x, y, yaw = self.action_to_world(action)
        return self._execute(primitive, x, y, None, yaw)

    def step_world(self, primitive: str, x: float, y: float, yaw: float, z: float | None = None):
        """Step with a world-coordinate command (metres, radians), e.g. from the pixel-wise DQN that
        picks its own pixel and rotation; z None = the env's height rule. Same return as `step`."""
        if primitive not in self.primitives:
            raise ValueError(f"primitive {primitive!r} is not one of this env's primitives {self.primitives}")
        return self._execute(primitive, float(x), float(y), z, float(yaw))

    def render(self):
        if self.render_mode == "rgb_array" and self._frame is not None:
            return self._frame.color.copy()
        return None

    def close(self) -> None:
        self._close_cell()
        super().close()

    # -- actions ---------------------------------------------------------------------------------

    def action_to_world(self, action) -> tuple[str, float, float, float]:
        """(primitive, x, y, yaw) in `world` of an action of this env's action space."""
        ws = self.cell_config.workspace
        if self.action_type == "discrete":
            index = int(np.asarray(action).reshape(-1)[0]) if np.ndim(action) else int(action)
            if not 0 <= index < self.action_space.n:
                raise ValueError(f"action {index} outside Discrete({self.action_space.n})")
            p, k, row, col = np.unravel_index(index, self.action_shape)
            primitive = self.primitives[int(p)]
            x = ws.x_min + (col + 0.5) * (ws.x_max - ws.x_min) / self.grid_size
            y = ws.y_min + (row + 0.5) * (ws.y_max - ws.y_min) / self.grid_size
            turn = math.pi if primitive == "grasp" else 2.0 * math.pi
            return primitive, float(x), float(y), float(k * turn / self.num_rotations)
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(-1), -1.0, 1.0)
        if a.shape != (3,) or not np.all(np.isfinite(a)):
            raise ValueError(f"continuous action must be 3 finite numbers, got {action!r}")
        cx, cy = ws.center
        # The workspace is half-open: keep a = +1 just inside the upper bound.
        x = min(cx + a[0] * 0.5 * (ws.x_max - ws.x_min), ws.x_max - 0.5 * self.grid.resolution)
        y = min(cy + a[1] * 0.5 * (ws.y_max - ws.y_min), ws.y_max - 0.5 * self.grid.resolution)
        return "grasp", float(x), float(y), float(a[2] * math.pi / 2.0)

    def surface_height(self, x: float, y: float, depth: np.ndarray | None = None) -> float:
        """World z of the highest surface within +-height_window_m of (x, y); the table when empty."""
        depth = self._frame.depth if depth is None else depth
        row, col = (int(v) for v in self.grid.cell_of(x, y))
        reach = int(round(self.height_window_m / self.grid.resolution))
        window = depth[max(0, row - reach): row + reach + 1, max(0, col - reach): col + reach + 1]
        finite = window[np.isfinite(window)]
        height = float(finite.max()) if finite.size else 0.0
        return max(height, 0.0) + self.grid.workspace.z_min

    # -- one attempt -----------------------------------------------------------------------------

    def _execute(self, primitive: str, x: float, y: float, z: float | None, yaw: float):
        if self.cell is None or self._frame is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        if self._episode_over:
            raise gymnasium.error.ResetNeeded("the episode is over: call reset()")
        cell, before = self.cell, self._frame
        if z is None:
            z = self.surface_height(x, y)
        started = cell.sim_time
        cell.time_before_reset = None
        command = cell.grasp if primitive == "grasp" else cell.push
        outcome = command(x, y, float(z), yaw)
        self.last_outcome = outcome
        settled = cell.time_before_reset if outcome.scene_reset else cell.sim_time
        self._actions += 1
        self._scene_is_fresh = outcome.scene_reset
        self._frame = self._sense()

        changed = change_detected(before.depth, self._frame.depth, self.reward_config)
        result = compute_reward(primitive, outcome.executed, outcome.success, changed, self.targeted,
                                outcome.target_hit, outcome.scene_reset, self.reward_config)
        lifted = primitive == "grasp" and outcome.executed and outcome.success
        success = lifted and (outcome.target_hit if self.targeted else True)
        terminated = bool(lifted or outcome.scene_reset)
        truncated = bool(not terminated and self._actions >= self.max_actions)
        self._episode_over = terminated or truncated
        info = {
            "success": bool(success),
            "lifted": bool(lifted),
            "target_hit": bool(outcome.target_hit),
            "object_shape": outcome.object_shape,
            "target_shape": outcome.target_shape,  # the attempt's (a reset may have drawn the next)
            "primitive": primitive,
            "executed": bool(outcome.executed),
            "message": outcome.message,
            "command": (float(x), float(y), float(z), float(yaw)),
            "changed": bool(result.changed),
            "future": bool(result.future),  # the DQN label's future term applies (policy_node.rewards)
            "scene_reset": bool(outcome.scene_reset),
            "objects_remaining": int(outcome.objects_remaining),
            "actions": self._actions,  # attempts so far in this episode
            "action_sim_seconds": float(settled - started),
            "sim_seconds": float(settled - self._episode_start_sim),  # episode so far: the time to grasp
            **self._frame_info(self._frame),
        }
        return self._observation(self._frame), float(result.reward), terminated, truncated, info

    # -- sensing ---------------------------------------------------------------------------------

    def _sense(self) -> HeightmapFrame:
        cell = self.cell
        if self.target_mask_mode == "truth":
            labelled = labelled_heightmaps(cell, self.projector, self.grid)
            return HeightmapFrame(labelled.color, labelled.depth, labelled.shape_mask(self.target_shape))
        rgb, depth = cell.render()
        position, quaternion = cell.camera.pose
        color_hm, depth_hm = self.projector.heightmaps(rgb, depth, cell.camera.intrinsics,
                                                       CameraPose.from_arrays(position, quaternion))
        mask = None
        if self.identifier is not None:
            mask = np.asarray(self.identifier.target_mask(color_hm, depth_hm, self.target_shape)).astype(bool)
            if mask.shape != depth_hm.shape:
                raise ValueError(f"identifier returned a {mask.shape} mask for a {depth_hm.shape} heightmap")
        return HeightmapFrame(color_hm, depth_hm, mask)

    def _observation(self, frame: HeightmapFrame) -> np.ndarray:
        size = (self.observation_size, self.observation_size)
        resize = (lambda image: image) if size == frame.depth.shape else (
            lambda image: cv2.resize(image, size[::-1], interpolation=cv2.INTER_AREA))  # area: no aliasing
        height = np.clip(np.nan_to_num(frame.depth, nan=0.0), 0.0, self.depth_range_m)
        channels = [resize(frame.color), resize((height * (255.0 / self.depth_range_m)).astype(np.float32))[..., None]]
        if self.target_mask_mode != "none":
            channels.append(resize(frame.target_mask.astype(np.float32) * 255.0)[..., None])
        stacked = np.concatenate([np.rint(np.asarray(c, dtype=np.float32)) for c in channels], axis=-1)
        return np.clip(stacked, 0, 255).astype(np.uint8)

    def _frame_info(self, frame: HeightmapFrame) -> dict:
        """Full-resolution heightmaps for the pixel DQN (fresh arrays: a caller may keep or change them).

        Empty (NaN) depth cells read 0, the table, with `heightmap_empty` marking them: NaN never equals
        itself, so a NaN-bearing info could not pass Gymnasium's determinism check. `frame_from_info`
        restores the NaNs.
        """
        empty = ~np.isfinite(frame.depth)
        return {
            "heightmap_color": frame.color.copy(),
            "heightmap_depth": np.where(empty, np.float32(0.0), frame.depth).astype(np.float32),
            "heightmap_empty": empty,
            "target_mask": None if frame.target_mask is None else frame.target_mask.copy(),
        }

    def _reset_info(self, frame: HeightmapFrame) -> dict:
        targets = sum(o.shape == self.target_shape for o in self.cell.objects) if self.targeted else 0
        return {"target_shape": self.target_shape, "objects_remaining": len(self.cell.objects),
                "targets_remaining": int(targets), "actions": 0, "sim_seconds": 0.0, **self._frame_info(frame)}

    def _close_cell(self) -> None:
        if self.cell is not None:
            self.cell.close()
            self.cell = None
