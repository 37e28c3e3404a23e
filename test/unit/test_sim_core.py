"""grasp_sim_node core: real PyBullet physics, no ROS."""

import math

import numpy as np
import pybullet as p
import pytest

from cell_contract.geometry import quaternion_to_matrix
from grasp_sim_node.cell import CellConfig, GraspCell
from grasp_sim_node.objects import BLOCK_SHAPES, TRAINING_SHAPES


@pytest.fixture
def clutter():
    """The default scene: eight blocks dropped and settled."""
    cell = GraspCell(CellConfig(seed=3))
    yield cell
    cell.close()


@pytest.fixture
def cell():
    """One object dropped, for tests that replace the scene (`isolate`) or need none: the same arm, table and
    physics without settling eight blocks first."""
    cell = GraspCell(CellConfig(seed=3, num_objects=1))
    yield cell
    cell.close()


def isolate(cell: GraspCell, shape: str = "cube", xy=(0.5, 0.0), yaw: float = 0.0):
    """Replace the scene by one object of `shape` lying at rest at `xy`."""
    for obj in cell.objects:
        p.removeBody(obj.body, physicsClientId=cell.client)
    obj = cell.factory.create_shape(shape, 100, (xy[0], xy[1], 0.06), p.getQuaternionFromEuler((0, 0, yaw)), cell.rng)
    cell.objects = [obj]
    cell.settle()
    return obj


def grasp_the_last_of(cell: GraspCell, shape: str):
    """Leave only the scene's first object of `shape` (as it lies) and grasp it at its centre."""
    target = next(o for o in cell.objects if o.shape == shape)
    for obj in [o for o in cell.objects if o is not target]:
        p.removeBody(obj.body, physicsClientId=cell.client)
    cell.objects = [target]
    cell.settle()
    (x, y, _), top = top_of(cell, target)
    return cell.grasp(x, y, top, 0.0)


def top_of(cell, obj):
    position, _ = cell.object_pose(obj)
    low, high = p.getAABB(obj.body, physicsClientId=cell.client)
    return position, high[2]


def test_default_scene_is_cluttered_blocks(clutter):
    assert len(clutter.objects) == 8
    assert {o.shape for o in clutter.objects} <= set(BLOCK_SHAPES)
    ws = clutter.config.workspace
    positions = np.array([clutter.object_pose(o)[0] for o in clutter.objects])
    assert all(ws.contains(x, y) for x, y, _ in positions)
    for obj in clutter.objects:
        assert 0.038 <= max(obj.scale[:2]) <= 0.106
    distances = np.linalg.norm(positions[:, None, :2] - positions[None, :, :2], axis=2) + np.eye(8)
    assert (distances.min(axis=1) < 0.10).mean() >= 0.5  # most objects have a close neighbour


def test_grasp_centred_on_isolated_cube_succeeds(cell):
    obj = isolate(cell, "cube")
    (x, y, _), top = top_of(cell, obj)
    outcome = cell.grasp(x, y, top, 0.0)
    assert outcome.executed and outcome.success
    assert outcome.object_id == obj.object_id and outcome.object_shape == "cube"
    assert outcome.attempt == 1


WORKSPACE_POINTS = [(0.5, 0.0, 0.05), (0.38, -0.1, 0.03), (0.65, 0.15, 0.03), (0.29, -0.21, 0.01),
                    (0.29, 0.21, 0.01), (0.71, -0.21, 0.01), (0.71, 0.21, 0.01), (0.3, 0.0, 0.005)]


def test_the_arm_reaches_every_rotation_across_the_workspace(cell):
    # The wrist (joint 7) cannot hold about half of all hand yaws; at those the IK missed the
    # point by 20-150 mm (measured). The equivalent half-turned hand reaches it.
    misses_without_the_flip = 0
    for point in WORKSPACE_POINTS:
        for rotation in range(16):
            yaw = rotation * math.pi / 8
            chosen = cell.arm.reachable_closing_yaw(point, yaw)
            assert math.isclose(math.remainder(chosen - yaw, math.pi), 0.0, abs_tol=1e-9)  # same grasp
            assert cell.arm.reach_error(point, chosen) < 0.012, (point, rotation)
            misses_without_the_flip += cell.arm.reach_error(point, yaw) > 0.015
    assert misses_without_the_flip >= 10  # the test would catch the fault it guards against


@pytest.mark.parametrize("rotation", range(16))
def test_an_isolated_cube_is_grasped_at_every_rotation(cell, rotation):
    # lies 45 degrees round, so every closing yaw meets it within the 8 cm opening
    obj = isolate(cell, "cube", xy=(0.38, -0.1), yaw=math.pi / 4)
    (x, y, _), top = top_of(cell, obj)
    outcome = cell.grasp(x, y, top, rotation * math.pi / 8)
    assert outcome.success and outcome.yaw == pytest.approx(rotation * math.pi / 8)


def test_grasp_closes_across_a_bar_when_yaw_is_its_short_axis(cell):
    # The 10 x 5 x 5 cm bar lies along world y; closing along x (yaw 0) takes it across its 5 cm side.
    obj = isolate(cell, "bar", yaw=math.pi / 2)
    (x, y, _), top = top_of(cell, obj)
    outcome = cell.grasp(x, y, top, 0.0)
    assert outcome.success and outcome.object_shape == "bar" and outcome.objects_removed == 1
    assert not outcome.double_lift and outcome.lifted_shapes == "bar"


@pytest.mark.parametrize("shape", ["bar", "flat_bar", "half_cylinder"])
def test_a_long_block_grasped_along_its_long_side_fails(cell, shape):
    # 10 cm along world x, past the 8 cm opening: the fingers land on its ends and must neither
    # sink into them nor carry it off
    obj = isolate(cell, shape, yaw=0.0)
    (x, y, _), top = top_of(cell, obj)
    outcome = cell.grasp(x, y, top, 0.0)
    assert outcome.executed and not outcome.success and outcome.objects_removed == 0
    assert outcome.lifted_shapes == "" and [o.object_id for o in cell.objects] == [obj.object_id]


def test_an_object_riding_on_the_held_one_is_a_double_lift(cell):
    # a cube standing on one end of a bar that lies along world y; the fingers close across the
    # bar's 5 cm side at its other half, and the cube comes up with it
    isolate(cell, "bar", yaw=math.pi / 2)
    bar = cell.objects[0]
    (x, y, _), top = top_of(cell, bar)
    rider = cell.factory.create_shape("cube", 101, (x, y + 0.025, top + 0.026), (0, 0, 0, 1))
    bystander = cell.factory.create_shape("cylinder", 102, (0.4, -0.15, 0.03), (0, 0, 0, 1))
    cell.objects += [rider, bystander]
    cell.settle()
    outcome = cell.grasp(x, y - 0.02, top, 0.0)
    assert outcome.success and outcome.double_lift and outcome.objects_removed == 2
    assert outcome.object_shape == "bar" and outcome.lifted_shapes == "bar,cube"  # the held one first
    assert cell.objects == [bystander] and not outcome.scene_reset


def test_grasp_at_empty_spot_fails(cell):
    isolate(cell, "cube", xy=(0.4, -0.15))
    outcome = cell.grasp(0.62, 0.15, 0.0, 0.0)
    assert outcome.executed and not outcome.success and outcome.object_id == -1


def test_push_moves_the_object_it_hits(cell):
    obj = isolate(cell, "cube", xy=(0.5, 0.0))
    before, _ = cell.object_pose(obj)
    outcome = cell.push(0.44, 0.0, 0.0, 0.0)  # start 6 cm behind it, push along +x
    after, _ = cell.object_pose(obj)
    assert outcome.success and outcome.object_id == obj.object_id
    assert after[0] - before[0] > 0.02


@pytest.mark.parametrize("command, reason", [
    ((math.nan, 0.0, 0.0, 0.0), "non-finite"),
    ((0.5, 0.0, 0.0, math.inf), "non-finite"),
    ((0.9, 0.0, 0.0, 0.0), "outside workspace"),
    ((0.5, 0.224, 0.0, 0.0), "outside workspace"),  # y_max is excluded
])
def test_bad_commands_are_rejected_not_executed(cell, command, reason):
    steps = cell.clock.steps
    outcome = cell.grasp(*command)
    assert not outcome.executed and reason in outcome.message
    assert cell.clock.steps == steps and cell.grasp_attempts == 0


def test_same_seed_same_scene_and_outcomes():
    def run(seed):
        cell = GraspCell(CellConfig(seed=seed, num_objects=5))
        poses = [tuple(np.round(cell.object_pose(o)[0], 6)) for o in cell.objects]
        results = [cell.grasp(0.5 + 0.02 * i, 0.01 * i, 0.03, 0.3 * i).success for i in range(3)]
        final = [tuple(np.round(cell.object_pose(o)[0], 6)) for o in cell.objects]
        cell.close()
        return poses, results, final

    assert run(7) == run(7)
    assert run(7)[0] != run(8)[0]


def test_centre_pixel_depth_lands_on_table(cell):
    isolate(cell, "cube", xy=(0.35, 0.18))  # keep the optical axis' hit point clear
    _, depth = cell.render()
    intr = cell.camera.intrinsics
    v, u = int(intr.cy), int(intr.cx)
    d = float(depth[v, u])
    ray = np.array([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, 1.0]) * d
    (px, py, pz), q = cell.camera.pose
    point = quaternion_to_matrix(*q) @ ray + np.array([px, py, pz])
    assert abs(point[2]) < 0.002
    assert np.isfinite(depth).all()  # the table fills the view


def test_empty_scene_is_reset(clutter):
    obj = isolate(clutter, "cube")
    (x, y, _), top = top_of(clutter, obj)
    outcome = clutter.grasp(x, y, top, 0.0)
    assert outcome.success and outcome.scene_reset
    assert outcome.objects_remaining == len(clutter.objects) == 8


def test_novel_and_mixed_sets():
    cell = GraspCell(CellConfig(seed=1, object_set="novel"))
    assert {o.shape for o in cell.objects} == {"novel"}
    assert all(o.name.startswith("random_urdf_") and o.name.endswith("0") for o in cell.objects)
    cell.reconfigure(object_set="mixed", num_objects=12)
    cell.reset_scene()
    shapes = [o.shape for o in cell.objects]
    assert "novel" in shapes and any(s in TRAINING_SHAPES for s in shapes)
    cell.close()


def test_targeted_outcome_marks_target_hit(cell):
    cell.reconfigure(target_shape="cube")
    obj = isolate(cell, "cube")
    (x, y, _), top = top_of(cell, obj)
    outcome = cell.grasp(x, y, top, 0.0)
    assert outcome.target_shape == "cube" and outcome.target_hit


def test_novelty_schedule_switches_sets_after_n_attempts():
    cell = GraspCell(CellConfig(seed=2, novelty_after=2, novelty_set="novel"))
    first = cell.grasp(0.3, -0.2, 0.0, 0.0)
    assert not first.scene_reset or {o.shape for o in cell.objects} != {"novel"}
    second = cell.grasp(0.3, -0.2, 0.0, 0.0)
    assert second.scene_reset and cell.config.object_set == "novel"
    assert {o.shape for o in cell.objects} == {"novel"}
    cell.close()


def test_world_rebuild_keeps_the_cell_working_and_deterministic():
    """Every `rebuild_world_every` scenes the client is replaced (PyBullet never frees the
    shapes of removed bodies); scenes, sensing and outcomes carry on, still seeded."""
    def run():
        cell = GraspCell(CellConfig(seed=4, num_objects=3, object_set="mixed", rebuild_world_every=2))
        outcomes = []
        for _ in range(3):
            cell.reset_scene()
            obj = cell.objects[0]
            (x, y, _), top = top_of(cell, obj)
            outcomes.append((cell.grasp(x, y, top, 0.0).success, len(cell.objects)))
        rgb, depth = cell.render()
        assert rgb.shape[:2] == depth.shape and np.isfinite(depth).all()
        assert p.getNumBodies(physicsClientId=cell.client) == 2 + len(cell.objects)  # table, arm, objects
        builds = cell.world_builds
        cell.close()
        return builds, outcomes

    builds, outcomes = run()
    assert builds == 2  # built once, rebuilt at the reset that starts scene 3
    assert run() == (builds, outcomes)


def test_targeted_scenes_always_hold_the_target_and_reset_when_it_is_gone():
    cell = GraspCell(CellConfig(seed=5, num_objects=4, object_set="novel", target_shape="cylinder"))
    assert [o.shape for o in cell.objects].count("cylinder") == 1  # the novel set has none of its own
    outcome = grasp_the_last_of(cell, "cylinder")
    assert outcome.success and outcome.target_hit and outcome.scene_reset
    assert any(o.shape == "cylinder" for o in cell.objects)
    cell.close()


def test_retargeting_draws_each_scene_its_own_target_and_the_outcome_keeps_the_attempts():
    cell = GraspCell(CellConfig(seed=3, num_objects=3, object_set="train", target_shape="cube", retarget_each_scene=True))
    targets = []
    for _ in range(12):
        cell.reset_scene()
        targets.append(cell.target_shape)
        assert cell.target_shape in TRAINING_SHAPES
        assert any(o.shape == cell.target_shape for o in cell.objects)
    assert len(set(targets)) >= 3  # drawn, not fixed
    # The grasp that lifts the last target resets the scene, which draws the next target: the
    # outcome still names (and judges by) the target the attempt was made for.
    before = cell.target_shape
    outcome = grasp_the_last_of(cell, before)
    assert outcome.scene_reset and outcome.success and outcome.lifted_shapes == before
    assert outcome.target_shape == before and outcome.target_hit
    assert any(o.shape == cell.target_shape for o in cell.objects)
    cell.reconfigure(retarget_each_scene=False, target_shape="cylinder")  # a fixed target applies at once
    assert cell.target_shape == "cylinder"
    cell.close()


def test_labelled_render_marks_each_object_pixel_with_its_id(clutter):
    rgb, depth, object_ids = clutter.render_labelled()
    assert object_ids.shape == depth.shape and object_ids.dtype == np.int32
    seen = set(np.unique(object_ids)) - {-1}
    assert seen and seen <= {o.object_id for o in clutter.objects}
    assert np.nanmedian(depth[object_ids >= 0]) < np.nanmedian(depth[object_ids < 0])  # objects are nearer


def test_random_colours_replace_the_shapes_own():
    from cell_contract.shapes import SHAPE_COLOURS

    plain = GraspCell(CellConfig(seed=6, num_objects=6, object_set="train"))
    assert all(o.colour == SHAPE_COLOURS[o.shape] for o in plain.objects)
    plain.close()
    cell = GraspCell(CellConfig(seed=6, num_objects=6, object_set="train", random_colours=True))
    assert not any(o.colour == SHAPE_COLOURS[o.shape] for o in cell.objects)
    rgb, _, ids = cell.render_labelled()

    def hue_direction(colour):  # shading scales and whitens a colour; the chroma direction stays
        chroma = np.asarray(colour[:3], float) - np.mean(colour[:3])
        return chroma / (np.linalg.norm(chroma) + 1e-9)

    checked = 0
    for obj in cell.objects:
        pixels = rgb[ids == obj.object_id]
        if len(pixels) > 50:
            seen = hue_direction(pixels.mean(axis=0) / 255.0)
            assert seen @ hue_direction(obj.colour) > seen @ hue_direction(SHAPE_COLOURS[obj.shape]), obj.name
            checked += 1
    assert checked >= 3
    cell.close()
