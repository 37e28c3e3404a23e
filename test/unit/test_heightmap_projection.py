"""heightmap_node core: synthetic scenes with known answers, and fast path == reference."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cell_contract.geometry import rotation_to_quaternion
from cell_contract.grid import HeightmapGrid, Workspace
from cell_contract.geometry import quaternion_to_matrix
from cell_contract.images import depth_to_metres
from heightmap_node.projection import (
    CameraPose,
    FrameError,
    Projector,
    back_project,
    camera_rays,
    depth_window,
)
from heightmap_node.reference import reference_heightmaps
from heightmap_node.synthetic import (
    Box,
    Intrinsics,
    default_intrinsics,
    look_at,
    render,
    to_16uc1,
)

GRID = HeightmapGrid()
WS = GRID.workspace
TOP_DOWN = (1.0, 0.0, 0.0, 0.0)  # optical z -> world -z, x -> x, y -> -y: an exact rotation


def fast_and_reference(color, depth, intrinsics, pose, grid=GRID):
    fast = Projector(grid).heightmaps(color, depth, intrinsics, pose)
    ref = reference_heightmaps(color, depth, intrinsics, pose, grid)
    return fast, ref


def assert_identical(fast, ref):
    assert np.array_equal(fast[0], ref[0])
    assert fast[1].dtype == ref[1].dtype == np.float32
    assert np.array_equal(fast[1].view(np.uint32), ref[1].view(np.uint32))  # bit for bit, NaN included


def in_view(intrinsics, pose, grid, z=0.0):
    """Cells whose centre (at height z) projects inside the image: what the camera can see."""
    rows, cols = np.indices(grid.shape)
    x, y = grid.cell_center(rows, cols)
    p = np.stack([x, y, np.full_like(x, z)], axis=-1) - np.asarray(pose.position)
    cam = p @ pose.rotation()  # world -> optical: R^T p
    u = intrinsics.fx * cam[..., 0] / cam[..., 2] + intrinsics.cx
    v = intrinsics.fy * cam[..., 1] / cam[..., 2] + intrinsics.cy
    return (cam[..., 2] > 0) & (u >= 0.5) & (u <= intrinsics.width - 1.5) & (v >= 0.5) & (v <= intrinsics.height - 1.5)


def test_quaternion_round_trip():
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        r = quaternion_to_matrix(*q)
        assert np.allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.allclose(quaternion_to_matrix(*rotation_to_quaternion(r)), r, atol=1e-12)


def test_flat_table_from_tilted_pose_is_flat_within_0_2_mm():
    intrinsics = default_intrinsics(640, 480)
    eye = (0.93, -0.12, 0.52)  # off-axis, looking down at about 40 degrees, rolled
    pose = look_at(eye, target=(0.5, 0.03, 0.0), up=(0.2, 0.1, 1.0))
    color, depth = render(intrinsics, pose)
    fast, ref = fast_and_reference(color, depth, intrinsics, pose)
    assert_identical(fast, ref)
    heights = fast[1]
    visible = in_view(intrinsics, pose, GRID)
    assert visible.sum() > 0.5 * visible.size
    filled = np.isfinite(heights)
    assert filled[visible].mean() > 0.97  # far, grazing cells can fall between pixels
    assert np.nanmax(np.abs(heights - (-WS.z_min))) < 0.0002
    assert np.all(fast[0][filled] == (120, 120, 120)) and np.all(fast[0][~filled] == 0)


def test_box_footprint_and_height():
    res = GRID.resolution
    # Edges through cell centres, so every touched cell is partly covered: 31 x 21 cells.
    x0, y0 = WS.x_min + 100.5 * res, WS.y_min + 90.5 * res
    size = (30 * res, 20 * res, 0.05)
    box = Box(center=(x0 + size[0] / 2, y0 + size[1] / 2, size[2] / 2), size=size)
    intrinsics = default_intrinsics(640, 480, fov_x_deg=55.0)
    pose = CameraPose.from_arrays((x0 + 0.011, y0 - 0.007, 0.5), TOP_DOWN)
    color, depth = render(intrinsics, pose, [box])
    fast, ref = fast_and_reference(color, depth, intrinsics, pose)
    assert_identical(fast, ref)
    heights = fast[1]
    raised = heights > 0.01
    expected = np.zeros(GRID.shape, dtype=bool)
    expected[90:111, 100:131] = True
    assert np.array_equal(raised, expected)
    top = 0.05 - WS.z_min
    assert np.all(np.abs(heights[expected] - top) < 0.001)
    assert np.all(fast[0][expected] == box.color)


def test_box_seen_from_a_tilted_pose():
    box = Box(center=(0.52, -0.03, 0.03), size=(0.05, 0.07, 0.06), yaw=0.4)
    intrinsics = default_intrinsics(640, 480)
    pose = look_at((0.9, 0.15, 0.45), (0.5, 0.0, 0.0))
    color, depth = render(intrinsics, pose, [box])
    fast, ref = fast_and_reference(color, depth, intrinsics, pose)
    assert_identical(fast, ref)
    rows, cols = np.indices(GRID.shape)
    x, y = GRID.cell_center(rows, cols)
    c, s = np.cos(box.yaw), np.sin(box.yaw)
    bx = c * (x - box.center[0]) + s * (y - box.center[1])
    by = -s * (x - box.center[0]) + c * (y - box.center[1])
    res = GRID.resolution
    inner = (np.abs(bx) < box.size[0] / 2 - res) & (np.abs(by) < box.size[1] / 2 - res)
    outer = (np.abs(bx) > box.size[0] / 2 + res) | (np.abs(by) > box.size[1] / 2 + res)
    top = box.size[2] - WS.z_min
    assert np.all(np.abs(fast[1][inner] - top) < 0.001)  # the top face is seen everywhere
    assert np.nanmax(fast[1][outer]) < 0.0002 + -WS.z_min  # table or occlusion shadow (NaN)
    assert np.isnan(fast[1][outer]).sum() > 50  # the box does hide some table behind it


def single_point_frame(position, depth_value=0.5):
    """A 5x5 top-down camera at `position` whose centre pixel alone has depth: that pixel's
    ray is exactly (0, 0, -1), so its point is exactly (x, y, z - depth)."""
    intrinsics = Intrinsics(5, 5, 100.0, 100.0, 2.0, 2.0)
    depth = np.full((5, 5), np.nan, dtype=np.float32)
    depth[2, 2] = depth_value
    color = np.full((5, 5, 3), 200, dtype=np.uint8)
    return color, depth, intrinsics, CameraPose.from_arrays(position, TOP_DOWN)


@pytest.mark.parametrize("where, kept_cell", [
    ((WS.x_max, 0.0), None),
    ((0.5, WS.y_max), None),
    ((WS.x_max, WS.y_max), None),
    ((WS.x_min, WS.y_min), (0, 0)),
    ((WS.x_max - 1e-4, WS.y_max - 1e-4), (GRID.height - 1, GRID.width - 1)),
])
def test_half_open_workspace_in_x_and_y(where, kept_cell):
    color, depth, intrinsics, pose = single_point_frame((*where, 0.5))
    xyz, _ = Projector(GRID).points(color, depth, intrinsics, pose)
    assert xyz.shape == (1, 3) and np.all(xyz[0, :2] == np.float32(where))
    fast, ref = fast_and_reference(color, depth, intrinsics, pose)
    assert_identical(fast, ref)
    filled = np.argwhere(np.isfinite(fast[1]))
    if kept_cell is None:
        assert filled.size == 0
    else:
        assert [tuple(c) for c in filled] == [kept_cell]


def test_half_open_workspace_in_z():
    ws = Workspace(z_min=0.0, z_max=0.25)
    grid = HeightmapGrid(ws, 0.002)
    for camera_z, kept in ((0.5, True), (0.75, False)):  # point at z = 0 (= z_min) and 0.25 (= z_max)
        color, depth, intrinsics, pose = single_point_frame((0.5, 0.0, camera_z))
        fast, ref = fast_and_reference(color, depth, intrinsics, pose, grid)
        assert_identical(fast, ref)
        assert np.isfinite(fast[1]).sum() == int(kept)


def test_nan_and_zero_depth_give_no_points():
    intrinsics = default_intrinsics(64, 48)
    pose = look_at((0.5, 0.0, 0.6), (0.5, 0.0, 0.0), up=(1.0, 0.0, 0.0))
    color, depth = render(intrinsics, pose)
    raw = depth.copy()
    raw[:, :16] = np.nan
    raw[:, 16:32] = 0.0
    raw[:8, 32:] = np.inf
    raw[8:16, 32:] = -1.0
    metres = depth_to_metres(raw, "32FC1")
    projector = Projector(GRID)
    xyz, rgb = projector.points(color, metres, intrinsics, pose)
    assert xyz.shape[0] == rgb.shape[0] == 48 * 32 - 16 * 32
    millimetres = to_16uc1(depth)
    millimetres[:, :32] = 0
    xyz16, _ = projector.points(color, depth_to_metres(millimetres, "16UC1"), intrinsics, pose)
    assert xyz16.shape[0] == 48 * 32
    nothing = depth_to_metres(np.zeros((48, 64), np.uint16), "16UC1")
    fast, ref = fast_and_reference(color, nothing, intrinsics, pose)
    assert_identical(fast, ref)
    assert np.all(np.isnan(fast[1])) and not fast[0].any()


def test_16uc1_and_32fc1_agree_within_1_mm():
    box = Box(center=(0.45, 0.05, 0.04), size=(0.08, 0.06, 0.08))
    intrinsics = default_intrinsics(640, 480)
    pose = look_at((0.85, -0.1, 0.6), (0.5, 0.0, 0.0))
    color, depth = render(intrinsics, pose, [box])
    # Millimetre steps scatter the table by +-0.5 mm along the ray: with the default
    # z_min = -0.1 mm half of it would fall below the box, so give 16UC1 a few mm of slack.
    grid = HeightmapGrid(Workspace(z_min=-0.003), GRID.resolution)
    projector = Projector(grid)
    h32 = projector.heightmaps(color, depth_to_metres(depth, "32FC1"), intrinsics, pose)[1]
    h16 = projector.heightmaps(color, depth_to_metres(to_16uc1(depth), "16UC1"), intrinsics, pose)[1]
    both = np.isfinite(h32) & np.isfinite(h16)
    assert both.sum() > 0.9 * np.isfinite(h32).sum()
    diff = np.abs(h32 - h16)[both]
    # Cells on the box outline may pick a different (side vs top) point; the rest agree.
    assert np.mean(diff < 0.001) > 0.99
    rows, cols = np.indices(grid.shape)
    x, y = grid.cell_center(rows, cols)
    inner = (np.abs(x - 0.45) < 0.035) & (np.abs(y - 0.05) < 0.025)
    table = (np.abs(x - 0.45) > 0.05) | (np.abs(y - 0.05) > 0.04)
    for region in (inner & both, table & both):
        assert np.all(np.abs(h32 - h16)[region] < 0.001)


def test_ties_at_equal_z_go_to_the_last_pixel():
    intrinsics = Intrinsics(40, 30, 20.0, 20.0, 19.5, 14.5)  # coarse: many pixels per cell
    pose = CameraPose.from_arrays((0.5, 0.0, 0.25), TOP_DOWN)
    depth = np.full((30, 40), 0.25, dtype=np.float32)  # every point at exactly z = 0
    ids = np.arange(30 * 40)
    color = np.stack([ids % 256, ids // 256, np.zeros_like(ids)], axis=1).astype(np.uint8).reshape(30, 40, 3)
    grid = HeightmapGrid(Workspace(0.3, 0.7, -0.2, 0.2, -0.01, 0.1), 0.05)
    projector = Projector(grid)
    fast, ref = fast_and_reference(color, depth, intrinsics, pose, grid)
    assert_identical(fast, ref)
    xyz, _ = projector.points(color, depth, intrinsics, pose)
    assert np.all(xyz[:, 2] == 0)
    row, col = grid.cell_of(xyz[:, 0], xyz[:, 1])
    inside = grid.in_grid(row, col) & grid.workspace.contains_points(xyz)
    last = {}
    for pixel in np.flatnonzero(inside):
        last[(row[pixel], col[pixel])] = pixel  # pixels ascend: the last one seen is the largest
    assert len(last) == np.isfinite(fast[1]).sum() and max(np.bincount((row * 100 + col)[inside])) > 1
    for (r, c), pixel in last.items():
        assert tuple(fast[0][r, c]) == (pixel % 256, pixel // 256, 0)


def test_projector_follows_a_new_pose_and_rejects_bad_frames():
    intrinsics = default_intrinsics(80, 60)
    projector = Projector(GRID)
    for eye in ((0.5, 0.0, 0.6), (0.9, 0.2, 0.5)):
        pose = look_at(eye, (0.5, 0.0, 0.0), up=(1.0, 0.0, 0.0) if eye[0] == 0.5 else (0, 0, 1))
        color, depth = render(intrinsics, pose, [Box((0.5, 0.0, 0.02), (0.04, 0.04, 0.04))])
        assert_identical(projector.heightmaps(color, depth, intrinsics, pose),
                         reference_heightmaps(color, depth, intrinsics, pose, GRID))
    with pytest.raises(FrameError, match="differ in size"):
        projector.heightmaps(color[:-1], depth, intrinsics, pose)
    with pytest.raises(FrameError, match="does not match"):
        projector.heightmaps(color, depth, default_intrinsics(81, 60), pose)
    with pytest.raises(FrameError, match="not finite"):
        CameraPose.from_arrays((0.0, np.nan, 0.0), TOP_DOWN)
    with pytest.raises(FrameError, match="zero norm"):
        CameraPose.from_arrays((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0))


def test_point_cloud_is_the_reference_back_projection_of_valid_pixels():
    intrinsics = default_intrinsics(64, 48)
    pose = look_at((0.9, 0.1, 0.5), (0.5, 0.0, 0.0))
    color, depth = render(intrinsics, pose, [Box((0.5, 0.0, 0.03), (0.05, 0.05, 0.06))], table_extent=(0.2, 0.8, -0.3, 0.3))
    assert np.isnan(depth).any()
    projector = Projector(GRID)
    xyz, rgb = projector.points(color, depth, intrinsics, pose)
    valid = np.isfinite(depth.reshape(-1))
    assert np.array_equal(xyz, back_project(depth, camera_rays(intrinsics, pose.rotation()), pose.position)[valid])
    assert np.array_equal(rgb, color.reshape(-1, 3)[valid])
    inside, _ = projector.points(color, depth, intrinsics, pose, workspace_only=True)
    assert 0 < len(inside) < len(xyz) and np.all(WS.contains_points(inside))


def test_depth_window_is_a_superset_of_the_box():
    """Every depth whose point is in the box passes the window (it may pass a few more)."""
    rng = np.random.default_rng(3)
    intrinsics = default_intrinsics(64, 48)
    pose = look_at((0.95, 0.1, 0.5), (0.5, 0.0, 0.1))
    rays = camera_rays(intrinsics, pose.rotation())
    near, far = depth_window(rays, pose.position, WS)
    d = rng.uniform(0.0, 1.5, size=(200, rays.shape[1])).astype(np.float32)
    p = d[..., None] * rays.T + np.asarray(pose.position, dtype=np.float32)
    inside = WS.contains_points(p.reshape(-1, 3)).reshape(d.shape)
    window = (d >= near) & (d <= far)
    assert inside.any() and not np.any(inside & ~window)


@st.composite
def random_frames(draw):
    """Small random frames built to hit the corners: ties, NaN/0 depth, bounds, odd grids."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    width, height = draw(st.integers(1, 24)), draw(st.integers(1, 24))
    f = draw(st.floats(2.0, 60.0))
    intrinsics = Intrinsics(width, height, f, f * draw(st.floats(0.8, 1.25)),
                            draw(st.floats(-2.0, width + 2.0)), draw(st.floats(-2.0, height + 2.0)))
    res = draw(st.sampled_from([0.002, 0.005, 0.013, 0.03]))
    x_min, y_min = draw(st.floats(0.2, 0.4)), draw(st.floats(-0.3, -0.1))
    z_min = draw(st.sampled_from([-0.0001, 0.0, -0.05]))
    workspace = Workspace(x_min, x_min + draw(st.floats(0.05, 0.5)), y_min, y_min + draw(st.floats(0.05, 0.5)),
                          z_min, draw(st.floats(0.05, 0.4)))
    target = np.array([*workspace.center, 0.0])
    view = draw(st.sampled_from(["top_down", "look_at", "any"]))
    if view == "top_down":  # exact rotation: rays with exact zeros, points exactly on bounds
        pose = CameraPose.from_arrays(target + (0.0, 0.0, draw(st.floats(0.2, 0.8))), TOP_DOWN)
    elif view == "look_at":
        eye = target + rng.uniform(-0.4, 0.4, 3) + (0.0, 0.0, 0.6)
        pose = look_at(eye, target + rng.uniform(-0.1, 0.1, 3), up=rng.normal(size=3))
    else:
        pose = CameraPose.from_arrays(target + rng.uniform(-0.4, 0.4, 3) + (0, 0, 0.5), rng.normal(size=4))
    distance = float(np.linalg.norm(np.asarray(pose.position) - target))
    kind = draw(st.sampled_from(["continuous", "levels", "constant"]))
    if kind == "continuous":
        depth = distance * rng.uniform(0.3, 1.3, (height, width))
    elif kind == "levels":  # few distinct depths: many exact ties in z
        depth = distance * rng.choice([0.6, 0.8, 0.9, 1.0], size=(height, width))
    else:
        depth = np.full((height, width), distance * draw(st.floats(0.5, 1.2)))
    depth = depth.astype(np.float32)
    holes = rng.random((height, width))
    depth[holes < 0.1] = np.nan
    depth[(holes >= 0.1) & (holes < 0.15)] = 0.0  # the core itself must ignore d <= 0
    depth[(holes >= 0.15) & (holes < 0.17)] = -0.3
    depth[(holes >= 0.17) & (holes < 0.18)] = np.inf
    color = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    return color, depth, intrinsics, pose, HeightmapGrid(workspace, res)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_frames())
def test_fast_path_equals_reference(frame):
    color, depth, intrinsics, pose, grid = frame
    fast, ref = fast_and_reference(color, depth, intrinsics, pose, grid)
    assert_identical(fast, ref)


def test_fast_path_equals_reference_on_the_bench_frame():
    from heightmap_node.synthetic import bench_scene

    color, depth, intrinsics, pose = bench_scene()
    fast, ref = fast_and_reference(color, depth, intrinsics, pose)
    assert_identical(fast, ref)
    assert np.isfinite(fast[1]).mean() > 0.8 and np.nanmax(fast[1]) > 0.02
    rgb_view = np.ascontiguousarray(color[:, :, ::-1])[:, :, ::-1]  # what color_to_rgb makes of bgr8
    assert not rgb_view.flags.c_contiguous
    assert_identical(Projector(GRID).heightmaps(rgb_view, depth, intrinsics, pose), ref)


# A pinhole camera with fx != fy and cx != cy, so a swapped focal length or centre shows too.
PINHOLE = Intrinsics(8, 6, 100.0, 50.0, 3.0, 2.0)
# Optical frame looking along world +x from (0.1, 0.2, 0.3): optical x (right) = world -y, optical y (down) =
# world -z, optical z (forward) = world +x. Rotation columns (0, -1, 0), (0, 0, -1), (1, 0, 0); its quaternion
# by Shepperd's formula on that matrix (trace 0): w = 1/2, x = -1/2, y = 1/2, z = -1/2.
LOOKING_ALONG_X = ((0.1, 0.2, 0.3), (-0.5, 0.5, -0.5, 0.5))
# Pixel (u, v) at depth d is, in the optical frame, d * ((u - cx) / fx, (v - cy) / fy, 1): worked out here by
# hand for the corners, a pixel off the centre in u alone and one off it in v alone.
#   (u, v):   optical direction (x, y, 1)   world ray, looking along +x   world ray, top down (x, -y, -z)
HAND_RAYS = {
    (0, 0): ((-0.03, -0.04), (1.0, 0.03, 0.04), (-0.03, 0.04, -1.0)),
    (7, 0): ((0.04, -0.04), (1.0, -0.04, 0.04), (0.04, 0.04, -1.0)),
    (0, 5): ((-0.03, 0.06), (1.0, 0.03, -0.06), (-0.03, -0.06, -1.0)),
    (7, 5): ((0.04, 0.06), (1.0, -0.04, -0.06), (0.04, -0.06, -1.0)),
    (7, 2): ((0.04, 0.0), (1.0, -0.04, 0.0), (0.04, 0.0, -1.0)),  # right of the centre only
    (3, 5): ((0.0, 0.06), (1.0, 0.0, -0.06), (0.0, -0.06, -1.0)),  # below the centre only
    (3, 2): ((0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, -1.0)),  # the principal point
}


def test_camera_rays_follow_the_pinhole_model_worked_by_hand():
    along_x = CameraPose.from_arrays(*LOOKING_ALONG_X)
    np.testing.assert_allclose(along_x.rotation(), [[0, 0, 1], [-1, 0, 0], [0, -1, 0]], atol=1e-15)
    identity = camera_rays(PINHOLE, np.eye(3))
    rays_x = camera_rays(PINHOLE, along_x.rotation())
    rays_down = camera_rays(PINHOLE, CameraPose.from_arrays((0.5, 0.0, 0.4), TOP_DOWN).rotation())
    assert identity.shape == (3, 8 * 6) and identity.dtype == np.float32
    for (u, v), (optical, world_x, world_down) in HAND_RAYS.items():
        pixel = v * PINHOLE.width + u  # row-major
        np.testing.assert_allclose(identity[:, pixel], (*optical, 1.0), atol=1e-7, err_msg=f"pixel {(u, v)}")
        np.testing.assert_allclose(rays_x[:, pixel], world_x, atol=1e-7, err_msg=f"pixel {(u, v)}")
        np.testing.assert_allclose(rays_down[:, pixel], world_down, atol=1e-7, err_msg=f"pixel {(u, v)}")


def test_points_of_off_centre_pixels_are_the_hand_computed_ones():
    depth = np.full((6, 8), np.nan, dtype=np.float32)
    for (u, v) in HAND_RAYS:
        depth[v, u] = 0.5
    color = np.zeros((6, 8, 3), dtype=np.uint8)
    projector = Projector(GRID)
    # looking along +x from (0.1, 0.2, 0.3): 0.5 m ahead, 0.5 * 0.04 = 2 cm to the right (-y) per 4 px in u, and
    # 0.5 * 0.06 = 3 cm down (-z) per 3 px in v; pixels come back in row-major order
    xyz, _ = projector.points(color, depth, PINHOLE, CameraPose.from_arrays(*LOOKING_ALONG_X))
    by_hand = {(0, 0): (0.6, 0.215, 0.32), (7, 0): (0.6, 0.18, 0.32), (0, 5): (0.6, 0.215, 0.27),
               (7, 5): (0.6, 0.18, 0.27), (7, 2): (0.6, 0.18, 0.3), (3, 5): (0.6, 0.2, 0.27), (3, 2): (0.6, 0.2, 0.3)}
    order = sorted(by_hand, key=lambda uv: uv[1] * PINHOLE.width + uv[0])
    np.testing.assert_allclose(xyz, [by_hand[uv] for uv in order], atol=1e-6)
    # top down from (0.5, 0.0, 0.4): image right is world +x, image down is world -y, the points 0.5 m below it
    xyz, _ = projector.points(color, depth, PINHOLE, CameraPose.from_arrays((0.5, 0.0, 0.4), TOP_DOWN))
    by_hand = {(0, 0): (0.485, 0.02, -0.1), (7, 0): (0.52, 0.02, -0.1), (0, 5): (0.485, -0.03, -0.1),
               (7, 5): (0.52, -0.03, -0.1), (7, 2): (0.52, 0.0, -0.1), (3, 5): (0.5, -0.03, -0.1), (3, 2): (0.5, 0.0, -0.1)}
    np.testing.assert_allclose(xyz, [by_hand[uv] for uv in order], atol=1e-6)


def test_a_point_seen_off_centre_lands_in_its_hand_computed_heightmap_cell():
    # top down from (0.5, 0.0, 0.4), pixel (7, 0) at depth 0.325: world (0.5 + 0.325 * 0.04, 0.325 * 0.04, 0.075)
    # = (0.513, 0.013, 0.075), i.e. column floor((0.513 - 0.276) / 0.002) = 118, row floor((0.013 + 0.224) / 0.002)
    # = 118 (both mid-cell), height 0.075 - z_min; a flipped v would give row floor((-0.013 + 0.224) / 0.002) = 105
    depth = np.full((6, 8), np.nan, dtype=np.float32)
    depth[0, 7] = 0.325
    color = np.full((6, 8, 3), 9, dtype=np.uint8)
    heights = Projector(GRID).heightmaps(color, depth, PINHOLE, CameraPose.from_arrays((0.5, 0.0, 0.4), TOP_DOWN))[1]
    assert [tuple(c) for c in np.argwhere(np.isfinite(heights))] == [(118, 118)]
    assert heights[118, 118] == pytest.approx(0.075 - WS.z_min, abs=1e-6)
