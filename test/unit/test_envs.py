"""grasp_cell.envs: GraspCell-v0 on real PyBullet physics (no mocks).

Scenes are kept small (4 objects) so a step costs a fraction of a second; seed 5 is a scene whose
cube and whose other objects a centred top-down grasp lifts (checked by the assertions themselves).
"""

import importlib.util
import math

import cv2
import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from cell_contract.geometry import quaternion_to_yaw
from grasp_cell.envs import ENV_ID, GraspCellEnv
from grasp_cell.envs.grasp_cell_env import IDENTIFIER_MODULE, frame_from_info
from grasp_cell.targeted.ground_truth import NO_OBJECT, labelled_heightmaps
from policy_node.rewards import change_detected

SMALL_SCENE = {"object_set": "train", "num_objects": 4}
GRASPABLE_SEED = 5


def make(**options):
    return gymnasium.make(ENV_ID, **{**SMALL_SCENE, **options}).unwrapped


def centred_grasp(env: GraspCellEnv, target: bool) -> tuple[str, float, float, float]:
    """(shape, x, y, yaw): the most visible target (or non-target) object's centre from ground truth,
    closing across its faces."""
    cell = env.cell
    labelled = labelled_heightmaps(cell, env.projector, env.grid)
    candidates = [o for o in cell.objects if (o.shape == env.target_shape) == target]
    obj = max(candidates, key=lambda o: int(np.count_nonzero(labelled.object_ids == o.object_id)))
    rows, cols = np.nonzero(labelled.object_ids == obj.object_id)
    x, y = env.grid.cell_center(rows.mean(), cols.mean())
    yaw = quaternion_to_yaw(*cell.object_pose(obj)[1])
    return obj.shape, float(x), float(y), float(yaw)


@pytest.mark.parametrize("options", [
    {"action_type": "discrete"},
    {"action_type": "continuous", "reward": "targeted", "target_mask": "truth"},
])
def test_env_passes_the_gymnasium_checker(options):
    env = make(**options)
    try:
        check_env(env)  # spaces, seeded reset and step determinism, fresh data per call, render modes
        assert env.observation_space.shape == (64, 64, 5 if "target_mask" in options else 4)
    finally:
        env.close()
    assert env.cell is None  # close() released the PyBullet client


def test_seeded_reset_reproduces_the_scene_and_the_step():
    first, second = make(), make()
    try:
        obs_a, info_a = first.reset(seed=7)
        obs_b, info_b = second.reset(seed=7)
        assert np.array_equal(obs_a, obs_b)
        assert np.array_equal(info_a["heightmap_depth"], info_b["heightmap_depth"])
        step_a, step_b = first.step(1234), second.step(1234)
        assert np.array_equal(step_a[0], step_b[0]) and step_a[1:4] == step_b[1:4]
        assert step_a[4]["sim_seconds"] == step_b[4]["sim_seconds"] > 0
        obs_other, _ = second.reset(seed=8)
        assert not np.array_equal(obs_a, obs_other)
    finally:
        first.close()
        second.close()


def test_observation_holds_colour_depth_and_the_ground_truth_target_mask():
    env = make(reward="targeted", target_mask="truth", observation_size=224)
    try:
        obs, info = env.reset(seed=GRASPABLE_SEED)
        frame = frame_from_info(info)
        assert obs.shape == (224, 224, 5) and obs.dtype == np.uint8
        assert np.array_equal(obs[..., :3], frame.color)
        labelled = labelled_heightmaps(env.cell, env.projector, env.grid)
        assert np.array_equal(frame.target_mask, labelled.shape_mask("cube"))
        assert np.array_equal(obs[..., 4] > 127, frame.target_mask)
        height = np.clip(np.nan_to_num(frame.depth, nan=0.0), 0.0, env.depth_range_m)
        assert np.array_equal(obs[..., 3], np.rint(height * 255.0 / env.depth_range_m).astype(np.uint8))
        objects = labelled.object_ids != NO_OBJECT
        assert obs[..., 3][objects].mean() > 50 > obs[..., 3][~objects].mean()  # objects stand out of the table
        assert np.isnan(frame.depth).sum() == info["heightmap_empty"].sum()
    finally:
        env.close()


def test_retargeting_env_masks_each_scenes_own_target():
    env = make(reward="targeted", target_mask="truth", retarget_each_scene=True, observation_size=32)
    try:
        targets = []
        for seed in range(6):
            obs, info = env.reset(seed=seed)
            targets.append(env.target_shape)
            assert info["target_shape"] == env.target_shape
            labelled = labelled_heightmaps(env.cell, env.projector, env.grid)
            assert labelled.shape_mask(env.target_shape).any()  # the scene holds its target
            assert np.array_equal(frame_from_info(info).target_mask, labelled.shape_mask(env.target_shape))
        assert len(set(targets)) >= 2
    finally:
        env.close()


def test_targeted_rewards_on_real_physics():
    env = make(reward="targeted", target_shape="cube", max_actions=3)
    try:
        env.reset(seed=GRASPABLE_SEED)
        shape, x, y, yaw = centred_grasp(env, target=True)
        _, reward, terminated, truncated, info = env.step_world("grasp", x, y, yaw)
        assert (shape, reward, terminated, truncated) == ("cube", 1.0, True, False)
        assert info["success"] and info["target_hit"] and info["object_shape"] == "cube"
        assert info["actions"] == 1 and 0 < info["sim_seconds"] < 10
        with pytest.raises(gymnasium.error.ResetNeeded):
            env.step(0)

        env.reset()
        shape, x, y, yaw = centred_grasp(env, target=False)
        _, reward, terminated, _, info = env.step_world("grasp", x, y, yaw)
        assert shape != "cube" and reward == -1.0 and terminated
        assert info["lifted"] and not info["success"] and info["object_shape"] == shape

        _, info = env.reset(seed=GRASPABLE_SEED)
        # the bare table: the cell farthest from every object, well outside the gripper's reach of one
        before = frame_from_info(info).depth
        table = (np.nan_to_num(before, nan=0.0) <= 0.01).astype(np.uint8)
        distance = cv2.distanceTransform(table, cv2.DIST_L2, 5)
        row, col = np.unravel_index(int(np.argmax(distance)), distance.shape)
        assert distance.max() * env.grid.resolution > 0.08
        x, y = env.grid.cell_center(row, col)
        _, reward, terminated, truncated, info = env.step_world("grasp", float(x), float(y), 0.0)
        assert (reward, terminated, truncated) == (0.0, False, False)
        assert not info["lifted"] and not info["changed"]
        assert not change_detected(before, frame_from_info(info).depth)
        assert abs(info["command"][2] - env.grid.workspace.z_min) < 0.003  # z from the table under the point
    finally:
        env.close()


def test_episode_truncates_after_max_actions():
    env = make(max_actions=2)
    try:
        env.reset(seed=1)
        corner = 0  # grid cell (0, 0) at rotation 0: a bare workspace corner in this scene
        _, _, terminated, truncated, info = env.step(corner)
        assert not terminated and not truncated and info["actions"] == 1
        _, _, terminated, truncated, info = env.step(corner)
        assert not terminated and truncated and info["actions"] == 2
        assert info["sim_seconds"] > info["action_sim_seconds"] > 0
    finally:
        env.close()


def test_discrete_and_continuous_actions_map_to_the_workspace():
    env = GraspCellEnv(grid_size=16, num_rotations=8, primitives=("grasp", "push"))  # no cell until reset
    ws = env.cell_config.workspace
    assert env.action_space.n == 2 * 8 * 16 * 16
    assert env.action_to_world(0) == ("grasp", pytest.approx(ws.x_min + 0.014), pytest.approx(ws.y_min + 0.014), 0.0)
    last = env.action_to_world(env.action_space.n - 1)  # push, rotation 7, far corner
    assert last[0] == "push" and last[1] == pytest.approx(ws.x_max - 0.014) and last[2] == pytest.approx(ws.y_max - 0.014)
    assert last[3] == pytest.approx(7 * 2 * math.pi / 8)
    assert env.action_to_world(3 * 16 * 16)[3] == pytest.approx(3 * math.pi / 8)  # grasp: half a turn
    continuous = GraspCellEnv(action_type="continuous")
    _, x, y, yaw = continuous.action_to_world(np.array([1.0, -1.0, 1.0], dtype=np.float32))
    assert ws.contains(x, y) and y == pytest.approx(ws.y_min) and yaw == pytest.approx(math.pi / 2)
    assert continuous.action_to_world(np.zeros(3))[1:3] == pytest.approx(ws.center)
    with pytest.raises(ValueError):
        env.action_to_world(env.action_space.n)


def test_options_are_validated():
    with pytest.raises(ValueError, match="action_type"):
        GraspCellEnv(action_type="joint")
    with pytest.raises(ValueError, match="target mask"):
        GraspCellEnv(target_mask="truth", reward="grasp")
    with pytest.raises(ValueError, match="only grasps"):
        GraspCellEnv(action_type="continuous", primitives=("grasp", "push"))
    with pytest.raises(ValueError, match="target_shape"):
        GraspCellEnv(reward="targeted", target_shape="sphere")


def test_identifier_mask_needs_the_identifier_module():
    if importlib.util.find_spec(IDENTIFIER_MODULE) is not None:
        pytest.skip(f"{IDENTIFIER_MODULE} is installed; its own tests cover load_identifier")
    with pytest.raises(ValueError, match="shape_identifier"):
        GraspCellEnv(reward="targeted", target_mask="identifier:/nonexistent/weights.pt")


def test_identifier_mask_comes_from_the_identifier_file(tmp_path):
    if importlib.util.find_spec(IDENTIFIER_MODULE) is None:
        pytest.skip(f"{IDENTIFIER_MODULE} is not installed")
    import torch

    from policy_node.shape_identifier import ShapeSegmenter, load_identifier, save_identifier

    torch.manual_seed(0)
    path = save_identifier(tmp_path / "identifier.pt", ShapeSegmenter())  # untrained: any mask will do
    env = make(reward="targeted", target_mask=f"identifier:{path}", observation_size=224)
    try:
        obs, info = env.reset(seed=GRASPABLE_SEED)
        frame = frame_from_info(info)
        expected = load_identifier(path).target_mask(frame.color, frame.depth, "cube")
        assert np.array_equal(frame.target_mask, expected)
        assert np.array_equal(obs[..., 4] > 127, expected)
    finally:
        env.close()
