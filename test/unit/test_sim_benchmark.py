"""The benchmark's sim side in real PyBullet: the oracle on isolated blocks, scene files placed and
reloaded, the reset rules (max_failed_actions, max_scene_actions) and their reasons, the object sets."""

import math
from pathlib import Path

import numpy as np
import pybullet as p
import pytest

from cell_contract.grid import Workspace
from cell_contract.shapes import BLOCK_SHAPES, NOVEL_SHAPE
from grasp_sim_node.cell import CellConfig, GraspCell
from grasp_sim_node.scene_file import SceneFileError
from scripted_policy_node.floors import EDGE_MARGIN, ObjectBox, colour_grasp, heuristic_grasp, oracle_grasp

SCENES = Path(__file__).resolve().parents[2] / "scenes"


def boxes_of(cell):
    return [ObjectBox(*cell.object_box(o)) for o in cell.objects], [o.object_id for o in cell.objects]


@pytest.fixture(scope="module")
def cell():
    cell = GraspCell(CellConfig(seed=11, num_objects=1))
    yield cell
    cell.close()


@pytest.mark.parametrize("shape", BLOCK_SHAPES)
def test_the_oracle_grasps_an_isolated_block_at_any_yaw(cell, shape):
    for yaw in (0.4, 2.0):
        for obj in cell.objects:
            p.removeBody(obj.body, physicsClientId=cell.client)
        obj = cell.factory.create_shape(shape, 1000, (0.45, 0.05, 0.06), p.getQuaternionFromEuler((0, 0, yaw)), cell.rng)
        cell.objects = [obj]
        cell.settle()
        boxes, ids = boxes_of(cell)
        x, y, z, closing, picked = oracle_grasp(boxes, ids)
        assert picked == obj.object_id
        outcome = cell.grasp(x, y, z, closing)
        assert outcome.success and outcome.object_shape == shape and outcome.reset_reason == "cleared", (shape, yaw)


def test_the_oracle_takes_the_highest_object_first_and_skips_the_ones_it_failed_on():
    flat = ObjectBox((0.4, 0.0, 0.01), (0, 0, 0, 1), (0.1, 0.05, 0.02))
    tall = ObjectBox((0.6, 0.1, 0.025), (0, 0, math.sin(0.3), math.cos(0.3)), (0.1, 0.05, 0.05))
    x, y, z, yaw, picked = oracle_grasp([flat, tall], [7, 8])
    assert picked == 8 and (x, y) == (0.6, 0.1)
    assert math.isclose(z, 0.045)  # the fingertips at the centre's height: 2 cm below the command
    assert math.isclose(yaw, 0.6 + math.pi / 2, abs_tol=math.radians(1))  # across the 5 cm side (turned by 0.6)
    assert oracle_grasp([flat, tall], [7, 8], failed_on={8})[4] == 7
    assert oracle_grasp([flat, tall], [7, 8], failed_on={7, 8})[4] == 8
    assert oracle_grasp([], []) is None


def test_the_oracle_clamps_a_box_centre_outside_the_workspace_to_a_grasp_the_sim_executes():
    # an object whose origin is still inside (so the sim keeps it) but whose box centre lies past the far edge:
    # unclamped, every grasp of it would be rejected, and a rejection is no action that could end the scene
    workspace = Workspace()
    edge = ObjectBox((workspace.x_max + 0.01, workspace.y_min - 0.005, 0.02), (0, 0, 0, 1), (0.1, 0.05, 0.04))
    unclamped = oracle_grasp([edge], [3])
    assert not workspace.contains(*unclamped[:3])
    x, y, z, yaw, picked = oracle_grasp([edge], [3], workspace=workspace)
    assert picked == 3 and workspace.contains(x, y, z) and (x, y) == (workspace.x_max - EDGE_MARGIN,
                                                                     workspace.y_min + EDGE_MARGIN)
    assert (z, yaw) == tuple(unclamped[2:4])
    inside = ObjectBox((0.5, 0.0, 0.02), (0, 0, 0, 1), (0.1, 0.05, 0.04))
    assert oracle_grasp([inside], [1], workspace=workspace) == oracle_grasp([inside], [1])  # inside: untouched
    assert colour_grasp([edge], [(1, 0, 0)], (1, 0, 0), [3], workspace=workspace)[:2] == (x, y)


def test_the_colour_only_policy_takes_the_object_nearest_the_target_colour_wherever_it_lies():
    low = ObjectBox((0.4, 0.0, 0.01), (0, 0, 0, 1), (0.1, 0.05, 0.02))
    high = ObjectBox((0.6, 0.1, 0.025), (0, 0, 0, 1), (0.1, 0.05, 0.05))
    red, greenish = (0.85, 0.15, 0.15), (0.2, 0.7, 0.3)
    picked = colour_grasp([low, high], [red, greenish], (0.2, 0.75, 0.25), [7, 8])
    assert picked[4] == 8 and picked[:4] == oracle_grasp([high], [8])[:4]  # the oracle's grasp of that object
    assert colour_grasp([low, high], [red, greenish], (0.9, 0.1, 0.1), [7, 8])[4] == 7  # not the top object
    assert colour_grasp([low, high], [red, greenish], (0.9, 0.1, 0.1), [7, 8], failed_on={7})[4] == 8
    assert colour_grasp([], [], (1, 0, 0)) is None


def test_the_heuristic_takes_the_highest_point_on_any_grid_even_one_of_absurdly_small_cells():
    depth = np.full((60, 80), np.nan, np.float32)
    depth[20:30, 40:44] = 0.05  # a bar 4 cells wide along x, 10 long along y: closing across it is along x
    for resolution in (0.002, 1e-30):  # a MapMetaData may claim 1e-30 m cells: the 3 cm window stays the map
        row, col, yaw = heuristic_grasp(depth, resolution)
        assert 20 <= row < 30 and 40 <= col < 44
    assert abs(math.cos(heuristic_grasp(depth, 0.002)[2])) == pytest.approx(1.0, abs=1e-6)


def test_a_scene_file_is_placed_at_its_poses_and_every_reset_places_it_again(tmp_path):
    scene = tmp_path / "two.txt"
    scene.write_text("bar 0.2 0.4 0.6  0.45 -0.05 0.025  0 0 1.5708\nplate 1 1 0  0.60 0.10 0.0075  0 0 0.3\n")
    cell = GraspCell(CellConfig(seed=2, scene_file=str(scene)))
    try:
        assert [o.shape for o in cell.objects] == ["bar", "plate"] and cell.scene_objects == 2
        (x, y, z), q = cell.object_pose(cell.objects[0])
        assert np.allclose((x, y, z), (0.45, -0.05, 0.025), atol=0.003)
        assert abs(math.remainder(p.getEulerFromQuaternion(q)[2] - 1.5708, math.pi)) < 0.02
        assert cell.objects[0].colour == (0.2, 0.4, 0.6, 1.0)
        outcome = cell.grasp(0.45, -0.05, 0.05, 0.0)  # across the bar's 5 cm side
        assert outcome.success and outcome.objects_remaining == 1
        scene.write_text("cube 1 0 0  0.5 0 0.025  0 0 0\n")  # read again only when asked to
        cell.reset_scene()
        assert [o.shape for o in cell.objects] == ["bar", "plate"]
        cell.reload_scene_file()
        cell.reset_scene()
        assert [o.shape for o in cell.objects] == ["cube"]
        scene.write_text("cube 1 0 0  0.5 0 0.025  0 0\n")
        with pytest.raises(SceneFileError, match="two.txt:1:"):
            cell.reload_scene_file()
        cell.reset_scene()  # the last good file stays
        assert [o.shape for o in cell.objects] == ["cube"]
        with pytest.raises(SceneFileError, match="cannot read"):
            cell.reconfigure(scene_file=str(tmp_path / "absent.txt"))
        assert cell.config.scene_file == str(scene)  # refused: nothing changed
    finally:
        cell.close()


def test_a_mesh_file_in_a_scene_is_labelled_by_its_stem(tmp_path):
    import pybullet_data

    source = Path(pybullet_data.getDataPath()) / "random_urdfs" / "005" / "005.obj"
    (tmp_path / "cube.obj").write_bytes(source.read_bytes())
    (tmp_path / "blob.obj").write_bytes(source.read_bytes())
    (tmp_path / "s.txt").write_text("cube.obj 1 0 0  0.40 0 0.03  0 0 0 0.005\nblob.obj 0 1 0  0.60 0 0.03  0 0 0 0.01\n")
    cell = GraspCell(CellConfig(seed=2, scene_file=str(tmp_path / "s.txt")))
    try:
        assert [o.shape for o in cell.objects] == ["cube", NOVEL_SHAPE]
        small, large = (max(o.scale) for o in cell.objects)
        assert 0.02 < small < 0.06 and large / small == pytest.approx(2.0, rel=0.05)  # scaled as asked
        assert cell.objects[1].colour == (0.0, 1.0, 0.0, 1.0)
    finally:
        cell.close()


@pytest.fixture
def one_cube(tmp_path):
    scene = tmp_path / "one_cube.txt"
    scene.write_text("cube 1 0 0  0.60 0.15 0.025  0 0 0\n")
    return str(scene)


EMPTY_SPOT = (0.35, -0.15, 0.0, 0.0)


def test_max_failed_actions_resets_with_reason_failures_and_counts_pushes(one_cube):
    cell = GraspCell(CellConfig(seed=4, scene_file=one_cube, max_failed_actions=3))
    try:
        first, second = cell.grasp(*EMPTY_SPOT), cell.push(*EMPTY_SPOT)
        assert not first.success and not second.success and first.reset_reason == second.reset_reason == ""
        assert first.scene_objects == 1 and first.objects_removed == 0
        third = cell.grasp(*EMPTY_SPOT)
        assert third.scene_reset and third.reset_reason == "failures" and third.scene_objects == 1
    finally:
        cell.close()


def test_max_scene_actions_caps_a_scene_with_reason_action_cap(one_cube):
    cell = GraspCell(CellConfig(seed=4, scene_file=one_cube, max_scene_actions=2))
    try:
        first, second = cell.grasp(*EMPTY_SPOT), cell.grasp(*EMPTY_SPOT)
        assert (first.scene_reset, second.scene_reset) == (False, True) and second.reset_reason == "action_cap"
        rejected = cell.grasp(math.nan, 0.0, 0.0, 0.0)
        assert not rejected.executed and rejected.reset_reason == "" and rejected.scene_objects == 1
        (x, y, _), _ = cell.object_pose(cell.objects[0])
        cleared = cell.grasp(x, y, 0.05, 0.0)
        assert cleared.success and cleared.reset_reason == "cleared" and cleared.objects_removed == 1
    finally:
        cell.close()


def test_irregular_and_blocks_irregular_sets():
    cell = GraspCell(CellConfig(seed=1, num_objects=12, object_set="irregular"))
    try:
        assert {o.shape for o in cell.objects} == {NOVEL_SHAPE}
        names = [o.name for o in cell.objects]
        assert any("_piece_" in n for n in names) and any(n.startswith("random_urdf_") for n in names)
        assert all(n.endswith("5") for n in names if n.startswith("random_urdf_"))
        assert max(max(o.scale[:2]) for o in cell.objects) > 0.08  # some exceed the opening
        cell.reconfigure(object_set="blocks_irregular")
        cell.reset_scene()
        shapes = [o.shape for o in cell.objects]
        assert NOVEL_SHAPE in shapes and any(s in BLOCK_SHAPES for s in shapes)
    finally:
        cell.close()


ADVERSARIAL = sorted((SCENES / "adversarial").glob("*.txt"))


def test_at_least_ten_adversarial_cases_of_three_to_six_blocks_are_shipped():
    from grasp_sim_node.scene_file import parse_scene_file

    assert len(ADVERSARIAL) >= 10
    for path in ADVERSARIAL:
        assert 4 <= len(parse_scene_file(path)) <= 7, path  # 3-6 packed blocks and the isolated one


@pytest.mark.parametrize("path", ADVERSARIAL, ids=lambda path: path.stem)
def test_an_adversarial_case_loads_settles_stays_put_and_its_isolated_block_is_graspable(path):
    from grasp_sim_node.scene_file import parse_scene_file

    entries = parse_scene_file(path)
    cell = GraspCell(CellConfig(seed=0, scene_file=str(path)))
    try:
        assert len(cell.objects) == cell.scene_objects == len(entries)  # none fell out of the workspace
        assert cell.at_rest()
        for obj, entry in zip(cell.objects, entries):
            position, _ = cell.object_pose(obj)
            assert cell.config.workspace.contains(*position[:2])
            assert math.dist(position, entry.position) < 0.005, (obj.name, position, entry.position)  # packed as drawn
        isolated = cell.objects[-1]  # the sanity check: the oracle's grasp on it alone
        x, y, z, yaw, _ = oracle_grasp([ObjectBox(*cell.object_box(isolated))], [isolated.object_id])
        outcome = cell.grasp(x, y, z, yaw)
        assert outcome.success and outcome.object_id == isolated.object_id
    finally:
        cell.close()
