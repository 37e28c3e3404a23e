"""The static backdrop (table and parked arm rendered once) against drawing the whole scene every frame.

Both paths run side by side on the same seed and the same commands. Tolerances (also in
docs/performance.md): RGB identical on at least 99.9 % of the pixels, depth within 1e-5 m wherever either
path hit a surface and NaN in the same places, heightmaps within 1e-5 m and their colours identical on at
least 99.9 % of the cells, physics bit for bit the same.
"""

import math

import numpy as np
import pybullet as p
import pytest

from cell_contract.grid import HeightmapGrid
from grasp_sim_node.arm import PandaArm
from grasp_sim_node.backdrop import invisible_urdf, table_depth
from grasp_sim_node.camera import RGBDCamera
from grasp_sim_node.cell import CellConfig, GraspCell
from heightmap_node.projection import CameraPose, Projector

DEPTH_TOLERANCE_M = 1e-5
PIXEL_SHARE_TOLERANCE = 1e-3


def compare_frames(whole, composited):
    (rgb_a, depth_a), (rgb_b, depth_b) = whole, composited
    assert rgb_a.shape == rgb_b.shape and rgb_a.dtype == rgb_b.dtype
    assert depth_a.dtype == depth_b.dtype == np.float32
    assert np.array_equal(np.isnan(depth_a), np.isnan(depth_b))
    assert np.nanmax(np.abs(depth_a - depth_b)) <= DEPTH_TOLERANCE_M
    differing = (rgb_a != rgb_b).any(axis=-1).mean()
    assert differing <= PIXEL_SHARE_TOLERANCE, f"{differing:.2%} of the pixels differ in colour"


def heightmaps_of(cell, projector):
    rgb, depth = cell.render()
    position, quaternion = cell.camera.pose
    return projector.heightmaps(rgb, depth, cell.camera.intrinsics, CameraPose.from_arrays(position, quaternion))


@pytest.fixture
def cells():
    whole = GraspCell(CellConfig(seed=5, static_backdrop=False))
    composited = GraspCell(CellConfig(seed=5))
    yield whole, composited
    whole.close()
    composited.close()


def object_poses(cell):
    return np.array([np.concatenate(cell.object_pose(o)) for o in cell.objects])


def test_frames_and_heightmaps_match_drawing_the_whole_scene_and_physics_is_unchanged(cells):
    whole, composited = cells
    projector = Projector(HeightmapGrid())
    rng = np.random.default_rng(0)
    for step in range(6):
        compare_frames(whole.render(), composited.render())
        color_a, height_a = heightmaps_of(whole, projector)
        color_b, height_b = heightmaps_of(composited, projector)
        assert np.array_equal(np.isnan(height_a), np.isnan(height_b))
        assert np.nanmax(np.abs(height_a - height_b)) <= DEPTH_TOLERANCE_M
        assert (color_a != color_b).any(axis=-1).mean() <= PIXEL_SHARE_TOLERANCE
        # the hidden visual shapes change nothing in the physics: the same poses, bit for bit
        assert np.array_equal(object_poses(whole), object_poses(composited))
        target = whole.objects[int(rng.integers(len(whole.objects)))]
        (x, y, z), _ = whole.object_pose(target)
        command = (x, y, z + target.scale[2] / 2, float(rng.uniform(0, math.pi)))
        primitive = "push" if step % 3 == 2 else "grasp"
        a, b = getattr(whole, primitive)(*command), getattr(composited, primitive)(*command)
        assert (a.success, a.object_id, a.objects_remaining) == (b.success, b.object_id, b.objects_remaining)
    assert composited.backdrop.renders == 1  # the arm parks at one pose: the backdrop is drawn once


def test_labelled_frames_match(cells):
    whole, composited = cells
    rgb_a, depth_a, ids_a = whole.render_labelled()
    rgb_b, depth_b, ids_b = composited.render_labelled()
    compare_frames((rgb_a, depth_a), (rgb_b, depth_b))
    assert np.array_equal(ids_a, ids_b)
    assert set(np.unique(ids_b)) == {-1} | {o.object_id for o in composited.objects}


def test_an_arm_in_view_is_drawn_from_its_current_pose(cells):
    whole, composited = cells
    compare_frames(whole.render(), composited.render())
    for cell in cells:  # the hand above the workspace centre, in the middle of the picture
        cell.arm.teleport_to((0.5, 0.05, 0.25), p.getQuaternionFromEuler((math.pi, 0.0, 0.0)))
    rgb_b, depth_b, bodies = composited.camera.render(segmentation=True)
    assert (bodies == composited.arm.body).mean() > 0.01  # the arm really is in the picture
    compare_frames(whole.render(), (rgb_b, depth_b))
    assert composited.backdrop.renders == 2
    for cell in cells:
        cell.arm.go_home()
    compare_frames(whole.render(), composited.render())
    assert composited.backdrop.renders == 3


def test_table_depth_is_the_ray_plane_intersection_the_renderer_approximates():
    cell = GraspCell(CellConfig(seed=1, num_objects=1, static_backdrop=False))
    try:
        for obj in cell.objects:
            p.removeBody(obj.body, physicsClientId=cell.client)
        cell.objects = []
        _, rendered = cell.render()
        computed = table_depth(cell.camera)
        assert np.nanmax(np.abs(rendered - computed)) <= DEPTH_TOLERANCE_M
        centre = computed[cell.camera.config.height // 2, cell.camera.config.width // 2]
        assert centre == pytest.approx(cell.camera.config.eye[2], abs=2e-3)  # straight down onto z = 0
    finally:
        cell.close()


def test_invisible_urdfs_keep_their_bodies_but_draw_nothing():
    client = p.connect(p.DIRECT)
    try:
        arm = PandaArm(client, visual=False)
        table = p.loadURDF(invisible_urdf("plane.urdf"), physicsClientId=client)
        assert p.getNumJoints(arm.body, physicsClientId=client) == 12
        assert p.getDynamicsInfo(arm.body, 3, physicsClientId=client)[0] > 0  # masses from the original inertials
        assert p.getDynamicsInfo(table, -1, physicsClientId=client)[0] == 0  # the table stays static
        arm.teleport_to((0.5, 0.0, 0.2), p.getQuaternionFromEuler((math.pi, 0.0, 0.0)))
        _, depth = RGBDCamera(client).render()  # no backdrop: what the client itself draws
        assert np.isnan(depth).all()
    finally:
        p.disconnect(client)
