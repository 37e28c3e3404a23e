"""The shared-trunk Q network: its update against the whole maps, its rotation convention, its cost."""

import math

import numpy as np
import pytest
import torch
import torch.nn as nn
import torch.nn.functional as F

import policy_node.shared_trunk as shared_trunk
from cell_contract.grid import HeightmapGrid
from policy_node.actions import GRASP, action_pose, rotation_angle, wrap_angle
from policy_node.network import NetworkConfig, PixelQNetwork
from policy_node.network_factory import decision_macs, make_network
from policy_node.shared_trunk import SharedTrunkQNetwork

torch.set_num_threads(2)
GRID = HeightmapGrid()


def _with_biases(size=None) -> SharedTrunkQNetwork:
    """A shared network whose biases and rotation biases are not zero (a window's zero padding would show)
    and whose Q is not near zero (the output layer's small initial weights would hide errors)."""
    torch.manual_seed(0)
    net = make_network(NetworkConfig.preset("shared"))
    for module in net.modules():
        if isinstance(module, nn.Conv2d):
            nn.init.normal_(module.bias, std=0.1)
    for head in net.heads:
        nn.init.normal_(head.rotation_bias, std=0.1)
        nn.init.normal_(head.readout.weight, std=0.1)
        nn.init.normal_(head.rotation_readout, std=0.1)
        nn.init.normal_(head.rotation_readout_bias, std=0.1)
    return net


def _samples(size, n, seed=1):
    g = torch.Generator().manual_seed(seed)
    rows = torch.randint(0, size[0], (n,), generator=g)
    cols = torch.randint(0, size[1], (n,), generator=g)
    corners = torch.tensor([[0, 0], [size[0] - 1, size[1] - 1], [0, size[1] - 1], [size[0] - 1, 0]])
    rows[:4], cols[:4] = corners[:, 0], corners[:, 1]  # the windows and patches clamped at every side
    rotations = torch.randint(0, 16, (n,), generator=g)
    rotations[4:8] = torch.tensor([2, 6, 10, 14])  # 45 degrees: the farthest a patch's corner reaches
    images = torch.randint(0, 3, (n,), generator=g)
    # a grasp and its half turn at the same cell share one encoder window
    return (torch.cat([rotations, (rotations[:4] + 8) % 16]), torch.cat([rows, rows[:4]]),
            torch.cat([cols, cols[:4]]), torch.cat([images, images[:4]]))


def test_make_network_picks_the_class_by_what_is_rotated():
    assert isinstance(make_network(NetworkConfig.preset("shared")), SharedTrunkQNetwork)
    assert isinstance(make_network(NetworkConfig.preset("small")), PixelQNetwork)
    with pytest.raises(ValueError, match="rotate"):
        NetworkConfig(rotate="output")


@pytest.mark.parametrize("size", [(224, 224), (96, 130)])
def test_executed_q_gives_the_full_maps_values_and_gradients(size):
    net = _with_biases()
    x = torch.randn(3, 4, *size, generator=torch.Generator().manual_seed(2))
    rotations, rows, cols, images = _samples(size, 40)
    n = rotations.shape[0]
    prepared = net.prepare(x)
    full = net(x[images], rotations)[torch.arange(n), :, rows, cols]
    windowed = net.executed_q(None, rotations, rows, cols, images=images, prepared=prepared)
    reference = net.executed_q(None, rotations, rows, cols, images=images, prepared=prepared, windowed=False)
    scale = full.detach().abs().max().item()
    assert scale > 0.1
    assert torch.allclose(reference, full, rtol=0, atol=1e-6 * scale)
    assert torch.allclose(windowed, full, rtol=0, atol=1e-6 * scale)
    weights = list(net.parameters())
    for a, b in zip(torch.autograd.grad(full.sum(), weights), torch.autograd.grad(windowed.sum(), weights)):
        assert torch.allclose(b, a, rtol=1e-4, atol=1e-5 * float(a.abs().max()) + 1e-12)


@pytest.mark.parametrize("radius, value", [("PATCH_RADIUS", 1), ("FEATURE_RADIUS", 2)])
def test_a_patch_or_window_smaller_than_the_cell_reads_is_caught(monkeypatch, radius, value):
    """The comparison above can tell a window too small: with a patch radius of 1 or a feature radius of 2 it
    fails (the radii in use, 3 and 6, are the bounds worked out in shared_trunk; 2 and 3 already pass here)."""
    net = _with_biases()
    size = (224, 224)
    x = torch.randn(3, 4, *size, generator=torch.Generator().manual_seed(3))
    rotations, rows, cols, images = _samples(size, 60, seed=4)
    n = rotations.shape[0]
    full = net(x[images], rotations)[torch.arange(n), :, rows, cols]
    monkeypatch.setattr(shared_trunk, radius, value)
    windowed = net.executed_q(x[images], rotations, rows, cols)
    assert not torch.allclose(windowed, full, rtol=0, atol=1e-6 * full.detach().abs().max().item())


def test_q_maps_forward_and_batches_agree():
    net = _with_biases().eval()
    x = torch.randn(2, 4, 64, 96, generator=torch.Generator().manual_seed(5))
    with torch.inference_mode():
        maps = net.q_maps(x[:1])
        assert maps.shape == (2, 16, 64, 96) and torch.isfinite(maps).all()
        one = net(x[:1].expand(2, -1, -1, -1), torch.tensor([3, 12]))
        many = net.q_maps_many(x)
        per_state = net.q_maps_many(x, state_per_pass=True)
        grasp_only = net.q_maps(x[:1], heads=(GRASP,))
    torch.testing.assert_close(one[0], maps[:, 3], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(one[1], maps[:, 12], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(many, per_state, rtol=1e-5, atol=1e-6)
    assert torch.equal(grasp_only[GRASP], maps[GRASP]) and torch.isinf(grasp_only[1]).all()
    with pytest.raises(ValueError, match="one rotation per image"):
        net(x, torch.tensor([1]))


def test_a_rotation_bias_reaches_its_own_rotation_and_primitive_alone():
    """The bias is indexed by the rotation each image is evaluated at: raising rotation 5's grasp bias moves
    the grasp maps of rotation 5 and nothing else."""
    net = _with_biases().eval()
    x = torch.randn(1, 4, 64, 64, generator=torch.Generator().manual_seed(6))
    with torch.inference_mode():
        before = net.q_maps(x)
        net.heads[GRASP].rotation_bias[5] += 1.0
        after = net.q_maps(x)
    changed = (after - before).abs().amax(dim=(2, 3)) > 1e-6  # (primitive, rotation)
    expected = torch.zeros_like(changed)
    expected[GRASP, 5] = True
    assert torch.equal(changed, expected)


class DepthFeatures(nn.Module):
    """An encoder that passes the depth channel through, at the encoder's 1/4 resolution."""

    def forward(self, x):
        return F.avg_pool2d(x[:, 3:4], 4)


class OrientedHead(nn.Module):
    """Q(u) = f(u)^2 f(u + k along +col) in the action frame: peaks on a tall blob with a partner k cells
    along the rotation's action direction."""

    def __init__(self, k: int, weight: float) -> None:
        super().__init__()
        self.k, self.weight = k, weight

    def forward(self, rotated, index):
        depth = rotated[:, :1]  # the encoder's channel; the stem's follow it
        shifted = F.pad(depth[:, :, :, self.k:], (0, self.k))
        q = self.weight * depth * depth * shifted
        return q.repeat_interleave(2, dim=2).repeat_interleave(2, dim=3)  # the same Q in each cell's sub-cells


@pytest.mark.parametrize("rotation", range(16))
def test_rotation_index_i_evaluates_world_yaw_theta_i_and_maps_to_its_pose(rotation):
    """End to end through the features' rotation: heightmap -> features -> rotated -> Q -> arg-max -> pose."""
    row0, col0, dist = 96, 112, 64  # blob A; blob B 64 cells (12.8 cm) along world yaw
    yaw = rotation_angle(rotation)
    row1, col1 = row0 + dist * math.sin(yaw), col0 + dist * math.cos(yaw)
    rr, cc = np.mgrid[0:GRID.shape[0], 0:GRID.shape[1]]
    blob = lambda r, c, s: np.exp(-((rr - r) ** 2 + (cc - c) ** 2) / (2 * s ** 2)).astype(np.float32)  # noqa: E731
    depth = 0.06 * blob(row0, col0, 10.0) + 0.03 * blob(row1, col1, 10.0)
    x = torch.zeros(1, 4, *GRID.shape)
    x[0, 3] = torch.from_numpy(depth) / 0.03
    net = make_network(NetworkConfig.preset("shared")).eval()
    net.encoder = DepthFeatures()
    net.heads = nn.ModuleList([OrientedHead(dist // 8, 1.0), OrientedHead(dist // 8, 0.5)])  # 8 cells per feature
    with torch.inference_mode():
        q = net.q_maps(x)
    p, r, row, col = np.unravel_index(int(q.argmax()), tuple(q.shape))
    assert p == GRASP and r == rotation
    assert abs(row - row0) <= 8 and abs(col - col0) <= 8  # half a 16 mm feature cell
    px, py, _, pyaw = action_pose(GRID, r, row, col, depth)
    assert pyaw == pytest.approx(wrap_angle(rotation * math.pi / 8))
    x1, y1 = GRID.cell_center(row1, col1)
    assert abs(wrap_angle(math.atan2(y1 - py, x1 - px) - pyaw)) < 0.15


def test_decision_macs_count_every_convolution_of_a_decision():
    """Known answers: a hand count of each network's convolutions over 2 primitives x 16 rotations."""
    side = 160  # the 224 x 224 grid at 4 mm, padded to its diagonal
    w = 32
    quarter = (side // 4) ** 2
    encoder = (side // 2) ** 2 * w * 4 * 16 + quarter * 2 * w * w * 16 + 2 * quarter * 2 * w * 2 * w * 9
    stem = 16 * quarter * w * 4 * 16  # the rotated 8 mm input, kernel 4, to the 1/4 grid
    # on the shared features and the stem's: depthwise, pointwise, the sub-cells' shared readout and each rotation's
    heads = 16 * 2 * quarter * (3 * w * 9 + 3 * w * w + 4 * w + 4 * w)
    assert decision_macs(make_network(NetworkConfig.preset("shared")), GRID.shape) == encoder + stem + heads
    half = (side // 2) ** 2
    small_per_rotation = (half * w * 4 * 16 + quarter * 2 * w * w * 16 + 2 * quarter * 2 * w * 2 * w * 9
                          + 2 * quarter * 2 * w * w * 9 + half * w * 2 * w + 2 * half * w)
    assert decision_macs(make_network(NetworkConfig.preset("small")), GRID.shape) == 16 * small_per_rotation
