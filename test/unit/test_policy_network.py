"""Pixel-wise Q network: shapes, the rotation convention end to end, and pixel -> world pose."""

import math

import numpy as np
import pytest
import torch
import torch.nn as nn
import torch.nn.functional as F

from cell_contract.geometry import quaternion_to_yaw, yaw_to_quaternion
from cell_contract.grid import HeightmapGrid
from policy_node.actions import (
    GRASP, PUSH, action_pose, rotation_angle, rotation_yaw, symmetric_rotation, wrap_angle, yaw_to_rotation,
)
from policy_node.image_warps import padded_side, rotate
from policy_node.network import NetworkConfig, PixelQNetwork
from policy_node.precision import resolve_device

torch.set_num_threads(2)
GRID = HeightmapGrid()  # 224 x 224, 2 mm


def gaussian(shape, row, col, sigma):
    rr, cc = np.mgrid[0:shape[0], 0:shape[1]]
    return np.exp(-((rr - row) ** 2 + (cc - col) ** 2) / (2 * sigma ** 2)).astype(np.float32)


def test_primitive_channels_follow_the_contract():
    from cell_contract.names import PRIMITIVES
    assert PRIMITIVES[GRASP] == "grasp" and PRIMITIVES[PUSH] == "push"


@pytest.mark.parametrize("size", [(224, 224), (64, 64), (64, 96), (66, 71)])
def test_shapes(size):
    net = PixelQNetwork(NetworkConfig()).eval()
    x = torch.randn(1, 4, *size)
    with torch.inference_mode():
        q = net.q_maps(x)
        assert q.shape == (2, 16, *size)
        batch = net(torch.randn(3, 4, *size), torch.tensor([0, 5, 15]))
    assert batch.shape == (3, 2, *size)
    assert torch.isfinite(q).all()


def test_forward_matches_q_maps_for_the_same_rotation():
    net = PixelQNetwork(NetworkConfig()).eval()
    x = torch.randn(1, 4, 64, 64)
    with torch.inference_mode():
        all_maps = net.q_maps(x)
        one = net(x.expand(2, -1, -1, -1), torch.tensor([3, 11]))
    torch.testing.assert_close(one[0], all_maps[:, 3], rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(one[1], all_maps[:, 11], rtol=1e-4, atol=1e-5)


def test_target_mask_channel_and_input_checks():
    net = PixelQNetwork(NetworkConfig(in_channels=5))
    with torch.inference_mode():
        assert net.q_maps(torch.randn(1, 5, 64, 64)).shape == (2, 16, 64, 64)
    with pytest.raises(ValueError, match="5"):
        net.q_maps(torch.randn(1, 4, 64, 64))
    with pytest.raises(ValueError, match="too small"):
        net.q_maps(torch.randn(1, 5, 2, 64))
    with pytest.raises(ValueError, match="one rotation per image"):
        net(torch.randn(2, 5, 64, 64), torch.tensor([1]))


def test_presets_and_device():
    assert NetworkConfig.preset("large").input_downsample == 1
    with pytest.raises(ValueError):
        NetworkConfig.preset("huge")
    assert resolve_device("cpu").type == "cpu"
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")


def test_padded_side_covers_the_diagonal():
    for h, w in [(112, 112), (32, 32), (32, 48)]:
        side = padded_side(h, w)
        assert side >= math.hypot(h, w) and side % 4 == 0 and (side - h) % 2 == 0 and (side - w) % 2 == 0


# -- rotation convention --------------------------------------------------------------------------


@pytest.mark.parametrize("rotation", [0, 1, 3, 4, 6, 9, 13])
def test_rotate_brings_an_edge_along_yaw_onto_plus_col(rotation):
    """An image whose only content lies along world yaw theta_i is, after rotate(theta_i), along +col."""
    size, centre = 96, 47.5
    yaw = rotation_angle(rotation)
    image = np.zeros((size, size), np.float32)
    for t in np.linspace(8, 30, 40):  # a ray from the centre towards yaw: col = x, row = y
        image += gaussian(image.shape, centre + t * math.sin(yaw), centre + t * math.cos(yaw), 1.5)
    out = rotate(torch.from_numpy(image)[None, None], torch.tensor([yaw]))[0, 0].numpy()
    rows, cols = np.nonzero(out > 0.5 * out.max())
    assert np.all(cols > centre + 4), "the ray must point along +col"
    assert np.all(np.abs(rows - centre) < 3), "and stay on the centre row"


class OrientedDetector(nn.Module):
    """A hand-made trunk: Q(u) = depth(u)^2 * depth(u + k along +col) in the action frame, at half resolution.

    It peaks on a tall blob that has a partner blob k cells along the action direction, so the best
    rotation is the one whose yaw points from the tall blob to its partner.
    """

    def __init__(self, k: int) -> None:
        super().__init__()
        self.k = k

    def forward(self, x):
        depth = x[:, 3:4]
        shifted = F.pad(depth[:, :, :, self.k:], (0, self.k))
        q = F.avg_pool2d(depth * depth * shifted, 2)
        return torch.cat([q, 0.5 * q], 1)  # grasp, push


@pytest.mark.parametrize("rotation", range(16))
def test_q_peak_at_known_pixel_and_rotation_maps_to_world_pose_and_yaw(rotation):
    """End to end: heightmap -> rotated trunk -> Q maps -> arg-max -> (x, y, z, yaw) via cell_center."""
    row0, col0, dist = 100, 120, 40  # tall blob A at (100, 120); blob B 40 cells (8 cm) along world yaw
    yaw = rotation_angle(rotation)
    row1, col1 = row0 + dist * math.sin(yaw), col0 + dist * math.cos(yaw)  # row <-> y, col <-> x
    depth = 0.06 * gaussian(GRID.shape, row0, col0, 3.0) + 0.03 * gaussian(GRID.shape, row1, col1, 3.0)
    x = torch.zeros(1, 4, *GRID.shape)
    x[0, 3] = torch.from_numpy(depth) / 0.03
    net = PixelQNetwork(NetworkConfig(), trunk=OrientedDetector(k=dist // 2)).eval()  # trunk runs at 4 mm
    with torch.inference_mode():
        q = net.q_maps(x)
    assert q.shape == (2, 16, *GRID.shape)
    p, r, row, col = np.unravel_index(int(q.argmax()), tuple(q.shape))
    assert p == GRASP and r == rotation
    assert abs(row - row0) <= 2 and abs(col - col0) <= 2
    px, py, pz, pyaw = action_pose(GRID, r, row, col, depth)
    x0, y0 = GRID.cell_center(row0, col0)
    assert abs(px - x0) <= 0.0041 and abs(py - y0) <= 0.0041
    assert pz == pytest.approx(float(depth[row, col]) + GRID.workspace.z_min)
    assert pyaw == pytest.approx(wrap_angle(rotation * math.pi / 8))
    # the yaw points, in world, from blob A to blob B
    x1, y1 = GRID.cell_center(row1, col1)
    assert abs(wrap_angle(math.atan2(y1 - py, x1 - px) - pyaw)) < 0.1


class DepthCopy(nn.Module):
    """A rotation-blind trunk: the depth channel itself (half resolution) for both primitives."""

    def forward(self, x):
        q = F.avg_pool2d(x[:, 3:4], 2)
        return torch.cat([q, q], 1)


@pytest.mark.parametrize("shape, row0, col0", [((224, 224), 57, 170), ((66, 71), 20, 50)])
def test_rotating_back_keeps_every_rotation_aligned_with_the_world_grid(shape, row0, col0):
    depth = gaussian(shape, row0, col0, 4.0)
    x = torch.zeros(1, 4, *shape)
    x[0, 3] = torch.from_numpy(depth)
    net = PixelQNetwork(NetworkConfig(), trunk=DepthCopy()).eval()
    with torch.inference_mode():
        q = net.q_maps(x)[GRASP]  # (16, H, W)
    for r in range(16):
        row, col = np.unravel_index(int(q[r].argmax()), shape)
        assert abs(row - row0) <= 1 and abs(col - col0) <= 1, f"rotation {r} drifted to {(row, col)}"
    # corners stay covered in every rotation thanks to the diagonal padding
    corner = gaussian(shape, 3, 3, 3.0)
    x[0, 3] = torch.from_numpy(corner)
    with torch.inference_mode():
        q = net.q_maps(x)[GRASP]
    assert float(q[:, :8, :8].amax(dim=(1, 2)).min()) > 0.3 * float(q[0].max())


# -- geometry ---------------------------------------------------------------------------------------


def test_rotation_yaw_convention():
    assert rotation_yaw(0) == 0.0
    assert rotation_yaw(1) == pytest.approx(math.pi / 8)
    assert rotation_yaw(4) == pytest.approx(math.pi / 2)
    assert rotation_yaw(8) == pytest.approx(math.pi)
    assert rotation_yaw(12) == pytest.approx(-math.pi / 2)
    assert rotation_yaw(15) == pytest.approx(-math.pi / 8)
    for r in range(16):
        assert yaw_to_rotation(rotation_yaw(r)) == r
        assert yaw_to_rotation(rotation_angle(r) + 2 * math.pi) == r
        assert symmetric_rotation(symmetric_rotation(r)) == r
    assert symmetric_rotation(3) == 11


def test_rotation_conventions_follow_a_non_default_number_of_rotations():
    # the env and the small test agents use 4 or 8 rotations; with the default 16 nearly every answer here differs
    quarter = math.pi / 2
    assert [rotation_yaw(r, 4) for r in range(4)] == pytest.approx([0.0, quarter, math.pi, -quarter])
    assert rotation_angle(3, 4) == pytest.approx(3 * quarter)
    assert rotation_yaw(3, 8) == pytest.approx(3 * math.pi / 4) and rotation_yaw(5, 8) == pytest.approx(-3 * math.pi / 4)
    assert [yaw_to_rotation(y, 4) for y in (quarter, -quarter, 0.7, 1.0, math.pi, 2 * math.pi)] == [1, 3, 0, 1, 2, 0]
    assert yaw_to_rotation(3 * math.pi / 4, 8) == 3
    assert symmetric_rotation(1, 4) == 3 and symmetric_rotation(3, 8) == 7 and symmetric_rotation(0, 2) == 1
    depth = np.zeros(GRID.shape, np.float32)
    assert action_pose(GRID, 3, 10, 20, depth, num_rotations=8)[3] == pytest.approx(3 * math.pi / 4)
    assert action_pose(GRID, 1, 10, 20, depth, num_rotations=4)[3] == pytest.approx(quarter)


def test_action_pose_uses_cell_centres_and_heights():
    depth = np.full(GRID.shape, np.nan, np.float32)
    depth[10, 20] = 0.04
    x, y, z, yaw = action_pose(GRID, 4, 10, 20, depth)
    assert (x, y) == pytest.approx((0.276 + 20.5 * 0.002, -0.224 + 10.5 * 0.002))
    assert z == pytest.approx(0.04 - 0.0001) and yaw == pytest.approx(math.pi / 2)
    assert action_pose(GRID, 0, 0, 0, depth)[2] == pytest.approx(-0.0001)  # NaN -> table
    row, col = GRID.cell_of(x, y)
    assert (int(row), int(col)) == (10, 20)
    with pytest.raises(ValueError):
        action_pose(GRID, 0, 224, 0, depth)


def test_yaw_quaternion_round_trip():
    for yaw in np.linspace(-math.pi + 1e-6, math.pi, 17):
        q = yaw_to_quaternion(float(yaw))
        assert math.isclose(sum(v * v for v in q), 1.0)
        assert quaternion_to_yaw(*q) == pytest.approx(yaw, abs=1e-9)


def test_cropped_upsampling_equals_upsample_then_crop():
    from policy_node.image_warps import upsample_crop
    q = torch.randn(2, 2, 30, 30)
    for scale, crop in [(4, (12, 12, 96, 96)), (2, (1, 3, 44, 37)), (4, (0, 0, 120, 120))]:
        full = F.interpolate(q, scale_factor=scale, mode="bilinear", align_corners=False)
        top, left, h, w = crop
        torch.testing.assert_close(upsample_crop(q, scale, crop), full[:, :, top:top + h, left:left + w])


def test_precision_choices():
    from policy_node.precision import autocast, cpu_has_native_bf16, resolve_precision
    cpu = torch.device("cpu")
    assert resolve_precision("fp32", cpu) is None
    assert resolve_precision("bf16", cpu) is torch.bfloat16
    assert resolve_precision("auto", cpu) is (torch.bfloat16 if cpu_has_native_bf16() else None)
    with pytest.raises(ValueError):
        resolve_precision("fp8", cpu)
    net = PixelQNetwork(NetworkConfig()).eval()
    x = torch.randn(1, 4, 64, 64)
    with torch.inference_mode():
        exact = net.q_maps(x)
        with autocast(cpu, torch.bfloat16):
            fast = net.q_maps(x).float()
    assert fast.dtype == torch.float32 and fast.shape == exact.shape
    assert float((fast - exact).abs().max()) <= 0.02 * float(exact.abs().max()) + 1e-4


def test_a_network_first_run_under_bf16_autocast_keeps_fp32_rotation_grids():
    # the grids are cached on first use: made inside autocast they must still be the exact fp32 ones
    from policy_node.precision import autocast
    cpu = torch.device("cpu")
    x = torch.randn(1, 4, 64, 64)
    fresh = PixelQNetwork(NetworkConfig()).eval()
    with torch.inference_mode(), autocast(cpu, torch.bfloat16):
        fast = fresh.q_maps(x).float()
    assert torch.isfinite(fast).all()
    reference = PixelQNetwork(NetworkConfig()).eval()
    for key, grids in fresh._grids.items():
        assert grids.dtype == torch.float32
        back, side, _ = key
        torch.testing.assert_close(grids, reference.rotation_grids(side, back=back), rtol=0, atol=0)


def test_large_preset_runs():
    net = PixelQNetwork(NetworkConfig.preset("large", in_channels=5)).eval()
    with torch.inference_mode():
        q = net.q_maps(torch.randn(1, 5, 32, 36))
    assert q.shape == (2, 16, 32, 36) and torch.isfinite(q).all()


def _with_biases(cfg: NetworkConfig) -> PixelQNetwork:
    """A network whose biases are not zero, so a cropped window's zero padding would show."""
    torch.manual_seed(0)
    net = PixelQNetwork(cfg)
    for module in net.trunk.modules():
        if isinstance(module, nn.Conv2d):
            nn.init.normal_(module.bias, std=0.1)
    return net


def _executed_cells(size, n, rotations):
    generator = torch.Generator().manual_seed(1)
    rows = torch.randint(0, size[0], (n,), generator=generator)
    cols = torch.randint(0, size[1], (n,), generator=generator)
    rows[:2], cols[:2] = torch.tensor([0, size[0] - 1]), torch.tensor([0, size[1] - 1])  # corners: clamped windows
    return torch.arange(n) % rotations, rows, cols


@pytest.mark.parametrize("preset,size", [("small", (224, 224)), ("small", (96, 130)),
                                         pytest.param("large", (112, 112), marks=pytest.mark.slow)])
def test_executed_q_gives_the_full_maps_values_and_gradients_at_the_executed_cells(preset, size):
    net = _with_biases(NetworkConfig.preset(preset))
    n = 16
    x = torch.randn(n, 4, *size, generator=torch.Generator().manual_seed(2))
    rotations, rows, cols = _executed_cells(size, n, net.cfg.num_rotations)
    full = net(x, rotations)[torch.arange(n), :, rows, cols]
    windowed = net.executed_q(x, rotations, rows, cols)
    assert torch.allclose(windowed, full, rtol=0, atol=1e-6 * full.detach().abs().max().item() + 1e-9)
    weights = list(net.parameters())
    for a, b in zip(torch.autograd.grad(full.sum(), weights), torch.autograd.grad(windowed.sum(), weights)):
        assert torch.allclose(b, a, rtol=1e-4, atol=1e-5 * float(a.abs().max()) + 1e-12)


def test_a_window_smaller_than_the_receptive_field_is_caught(monkeypatch):
    net = _with_biases(NetworkConfig())
    n, size = 8, (224, 224)
    x = torch.randn(n, 4, *size, generator=torch.Generator().manual_seed(3))
    rotations, rows, cols = _executed_cells(size, n, net.cfg.num_rotations)
    full = net(x, rotations)[torch.arange(n), :, rows, cols]
    monkeypatch.setattr(net, "window_side", lambda: 24)  # the comparison above would fail for this
    assert not torch.allclose(net.executed_q(x, rotations, rows, cols), full, rtol=0, atol=1e-6 * full.detach().abs().max().item())


def test_cached_rotation_grids_give_the_q_maps_of_fresh_rotations_bit_for_bit():
    """q_maps samples with grids computed once per size; the maps are those of rotate() computing them afresh,
    and grids first built inside inference mode still serve a training pass."""
    from policy_node.image_warps import upsample_crop
    net = _with_biases(NetworkConfig())
    x = torch.randn(1, 4, 224, 224, generator=torch.Generator().manual_seed(4))
    with torch.inference_mode():
        cached = net.q_maps(x)
        padded, crop = net.prepare(x)
        angles = net.angles
        q = net.trunk(rotate(padded.expand(len(angles), -1, -1, -1), angles).contiguous(memory_format=torch.channels_last))
        fresh = upsample_crop(rotate(q.contiguous(), -angles), 2 * net.cfg.input_downsample, crop).transpose(0, 1)
    assert torch.equal(cached, fresh)
    rotations, rows, cols = _executed_cells((224, 224), 4, net.cfg.num_rotations)
    q = net.executed_q(x.expand(4, -1, -1, -1), rotations, rows, cols)
    q.sum().backward()
    assert all(p.grad is not None for p in net.trunk.parameters())
