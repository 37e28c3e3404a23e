"""The shared-trunk Q network (preset 'shared'): the trunk once per state, its features rotated.

The rotated-input networks (`network.PixelQNetwork`, presets 'narrow', the CPU default, and 'small') rotate the
input 16 times and run the whole trunk on each rotation: 4.1 GMAC a decision at full width, beyond what two
fp32 CPU cores do in 30 ms. Here the trunk runs once on the unrotated (prepared) input, and only what must see
the action frame runs per rotation. It does the fewest multiply-accumulates here and learns less: 35-63 % grasp success per
100 attempts where the rotated-input networks reached 74-86 % (results/network-check/), so it is not the default.

1. `prepare` as PixelQNetwork does (downsample to 4 mm cells, zero-pad to the square P that is rotated).
2. Encoder, once per state: the same two kernel-4 stride-2 convolutions and residual block(s) as the 'small'
   trunk, giving features at 1/4 of the prepared input (P/4 = 40 cells of 16 mm for the 224 x 224 grid).
3. Rotate the feature map into each rotation's action frame (the same rotation grids, at P/4).
4. One head per primitive at 1/4 (`RotationHead`): a depthwise 3x3 and a pointwise convolution, a bias for
   the rotation it evaluates, ReLU, and a readout (shared, plus the rotation's own correction) of each cell's
   2 x 2 sub-cells: Q at 1/2 (8 mm), as the 'small' network gives it. Why per rotation: the features are
   computed in the world frame, so a channel that answers to an edge at one world yaw answers to it whichever
   rotation is evaluated.
5. Rotate back by -theta, upsample bilinearly by 4 to the heightmap's cells, crop the padding.

0.45 GMAC a decision (`network_factory.decision_macs`): the encoder's 0.18 once, the rotated input's stem 0.05 and the
heads' 0.22 over 16 rotations and 2 primitives; the 'small' network does 4.10, 'narrow' 1.08. VPG's
Q maps are likewise computed coarse and upsampled (Zeng et al. 2018: 1/16 of the input, bilinear).

The update (`executed_q`) is exact for this network too and cheap: the loss reads one heightmap cell per
sample, which reads a few sub-cells of the rotated-back map, which read a 7 x 7 patch of the rotated features
(`PATCH_RADIUS`), which read the unrotated features within `FEATURE_RADIUS` cells, which read the input within
the encoder's receptive field. So the encoder runs on that unrotated window of the input alone (a grasp and its
half turn, at the same cell, share it), and the heads on the patch alone.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from .image_warps import sample, upsample_crop
from .network import NetworkConfig, ResidualBlock, RotationQNetwork

# How far the executed cell's Q reaches (c = where the cell lies in the rotated 1/4 map, rounded):
# - its bilinear upsampling reads the 2 x 2 rotated-back sub-cells (1/2) around it, each of which the rotation back
#   samples bilinearly from the 2 x 2 rotated sub-cells around its point: sub-cells within 1 + sqrt(2) of it,
#   which belong to the 1/4 cells within 2 of c on each axis;
# - the heads' 3x3 reads the rotated features within 1 more: PATCH_RADIUS 3 (its own border cells, padded with
#   zeros, are never read);
# - those 7 x 7 rotated cells lie within 3.5 sqrt(2) of the cell, and rotating samples each bilinearly from the
#   unrotated feature cells around it: within 6 of the cell's own on each axis, FEATURE_RADIUS.
# test_shared_trunk checks the values and gradients against the whole maps, and that too small a radius fails.
PATCH_RADIUS = 3
FEATURE_RADIUS = 6


class Encoder(nn.Module):
    """(N, C, P, P) -> (N, 2 * width, P/4, P/4): the 'small' trunk's layers below its heads."""

    def __init__(self, cfg: NetworkConfig) -> None:
        super().__init__()
        w = cfg.width
        self.down1 = nn.Conv2d(cfg.in_channels, w, 4, stride=2, padding=1)  # 1/2
        self.down2 = nn.Conv2d(w, 2 * w, 4, stride=2, padding=1)  # 1/4
        self.blocks = nn.Sequential(*[ResidualBlock(2 * w) for _ in range(cfg.res_blocks)])

    @property
    def input_margin(self) -> tuple[int, int]:
        """(below, above): input pixels beyond feature cell f's 4f..4f+3 that reach it. Two kernel-4 stride-2
        convolutions: 4f-3..4f+6; each residual block adds two 3x3 convolutions, 2 cells = 8 input pixels."""
        grow = 8 * len(self.blocks)
        return 3 + grow, 3 + grow

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        fine = F.relu(self.down1(x), inplace=True)
        return self.blocks(F.relu(self.down2(fine), inplace=True))


class RotationHead(nn.Module):
    """Rotated features (N, 3w, S, S: the shared ones and the stem's) and each image's rotation index -> Q
    (N, 1, 2S, 2S) for one primitive.

    A depthwise 3x3 and a pointwise convolution, the rotation's bias, ReLU, then a linear readout of four values
    per cell, which a pixel shuffle (Shi et al. 2016, sub-pixel convolution) lays out as the cell's 2 x 2
    sub-cells: Q at 1/2 of the prepared input (8 mm for the 224 x 224 grid), as the 'small' network's. The
    readout is shared by every rotation plus a correction of each rotation's own. Why the correction: the features
    are computed in the world frame, so what a channel says about an edge's direction, or about where in its cell
    something lies, means something else in each action frame. Why shared first: a readout of each rotation's
    alone learns from a 16th of the samples, and it did not learn (a greedy grasp on a blob after 120 steps: 0 of
    40 against the shared readout's 40 of 40, test_policy_learning's problem).
    """

    def __init__(self, cfg: NetworkConfig) -> None:
        super().__init__()
        channels, w, r = 3 * cfg.width, cfg.width, cfg.num_rotations  # shared features + the stem's
        self.spatial = nn.Conv2d(channels, channels, 3, padding=1, groups=channels)
        self.mix = nn.Conv2d(channels, w, 1)
        self.rotation_bias = nn.Parameter(torch.zeros(r, w))
        # the readout every rotation shares, which every sample trains, and each rotation's own correction to it,
        # which only that rotation's samples train (so it starts at zero: a 16th of the data each)
        self.readout = nn.Conv2d(w, 4, 1)
        self.rotation_readout = nn.Parameter(torch.zeros(r, 4, w))
        self.rotation_readout_bias = nn.Parameter(torch.zeros(r, 4))

    def forward(self, rotated: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
        hidden = F.relu(self.mix(self.spatial(rotated)) + self.rotation_bias[index][:, :, None, None], inplace=True)
        own = torch.einsum("nchw,noc->nohw", hidden, self.rotation_readout[index])
        q = self.readout(hidden) + own + self.rotation_readout_bias[index][:, :, None, None]
        return F.pixel_shuffle(q, 2)


class SharedTrunkQNetwork(RotationQNetwork):
    """Q(s, primitive, rotation, row, col) for every cell; see the module docstring."""

    output_stride = 2  # the heads run at 1/4 of the prepared input and give Q at 1/2 (their sub-cells)

    def __init__(self, cfg: NetworkConfig) -> None:
        super().__init__(cfg)
        self.encoder = Encoder(cfg)
        # the rotated input's own view, at 8 mm: one kernel-4 stride-2 convolution to the 1/4 grid (test_policy_learning's
        # bar, a grasp that must close across it: 0.65 greedy success after 200 steps without it, 0.94 with it,
        # 1.0 for the rotated-input network; the features alone carry too little of an edge's direction)
        self.stem = nn.Conv2d(cfg.in_channels, cfg.width, 4, stride=2, padding=1)
        self.heads = nn.ModuleList([RotationHead(cfg) for _ in range(cfg.num_primitives)])
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, nonlinearity="relu")
                nn.init.zeros_(module.bias)
        for head in self.heads:  # start near Q = 0 everywhere
            nn.init.normal_(head.readout.weight, std=1e-3)

    def _heads_q(self, rotated: torch.Tensor, index: torch.Tensor, heads: tuple[int, ...] | None) -> torch.Tensor:
        rotated = rotated.contiguous(memory_format=torch.channels_last)
        chosen = range(self.cfg.num_primitives) if heads is None else heads
        return torch.cat([self.heads[k](rotated, index) for k in chosen], 1)

    def _stem(self, rotated_half: torch.Tensor) -> torch.Tensor:
        return F.relu(self.stem(rotated_half.contiguous(memory_format=torch.channels_last)), inplace=True)

    def _rotated_back(self, features: torch.Tensor, half: torch.Tensor, index: torch.Tensor, crop,
                      heads) -> torch.Tensor:
        """Q maps (N, heads, H, W) from features (N, 2w, P/4, P/4) and the input at 8 mm (N, C, P/2, P/2), image n
        evaluated at rotation index[n]."""
        side = features.shape[-1]
        rotated = sample(features, self.grids_at(side, index))
        stem = self._stem(sample(half, self.grids_at(half.shape[-1], index)))
        q = self._heads_q(torch.cat([rotated, stem], 1), index, heads)  # (N, heads, 2 side, 2 side): the cells' sub-cells
        q = sample(q.contiguous(), self.grids_at(q.shape[-1], index, back=True))
        return upsample_crop(q, self.output_scale, crop)

    def rotated_q(self, padded: torch.Tensor, crop: tuple[int, int, int, int], rotations: torch.Tensor,
                  heads: tuple[int, ...] | None = None) -> torch.Tensor:
        """Q maps (N, primitives or len(heads), H, W) of prepared images at the given rotation indices."""
        features = self.encoder(padded.contiguous(memory_format=torch.channels_last))
        return self._rotated_back(features, F.avg_pool2d(padded, 2), self._rotation_indices(rotations), crop, heads)

    def _every_rotation(self, padded, crop, heads=None):
        n, r = padded.shape[0], self.cfg.num_rotations
        features = self.encoder(padded.contiguous(memory_format=torch.channels_last))  # once per state
        half = F.avg_pool2d(padded, 2)
        if n == 1:
            features, half = features.expand(r, -1, -1, -1), half.expand(r, -1, -1, -1)
        else:
            features, half = features.repeat_interleave(r, dim=0), half.repeat_interleave(r, dim=0)
        index = torch.arange(r, device=padded.device).repeat(n)
        return self._rotated_back(features, half, index, crop, heads)

    def window_side(self) -> int:
        """Side, in prepared-input pixels, of the unrotated window the encoder runs on for one executed cell:
        feature cells f - FEATURE_RADIUS .. f + FEATURE_RADIUS and the encoder's margins, on the stride of 4."""
        below, above = self.encoder.input_margin
        return 4 * (2 * FEATURE_RADIUS + 1 + -(-below // 4) + -(-above // 4))

    def _windowed_q(self, padded: torch.Tensor, crop: tuple[int, int, int, int], image: torch.Tensor,
                    rotations: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor, window: int) -> torch.Tensor:
        """executed_q on windows (see the module docstring for why the windows suffice)."""
        side = padded.shape[-1]
        image = image.tolist()
        index = self._rotation_indices(rotations)
        scale, feature_side = 4 * self.cfg.input_downsample, side // 4  # heightmap cells per feature cell
        top, left = crop[0], crop[1]
        below = -(-self.encoder.input_margin[0] // 4)
        # the unrotated window of each (image, cell): a grasp and its half turn share one encoder pass
        starts: dict[tuple[int, int, int], int] = {}
        sample_window = []
        for k, (r, c) in enumerate(zip(rows.tolist(), cols.tolist())):
            f_row = round((int(r) + top + 0.5) / scale - 0.5)
            f_col = round((int(c) + left + 0.5) / scale - 0.5)
            r0 = min(max(0, 4 * (f_row - FEATURE_RADIUS - below)), side - window)
            c0 = min(max(0, 4 * (f_col - FEATURE_RADIUS - below)), side - window)
            sample_window.append(starts.setdefault((image[k], r0, c0), len(starts)))
        keys = list(starts)
        pieces = torch.stack([padded[i, :, r0: r0 + window, c0: c0 + window] for i, r0, c0 in keys])
        local = self.encoder(pieces.contiguous(memory_format=torch.channels_last))
        cells = window // 4
        features = torch.stack([
            F.pad(local[w], (c0 // 4, feature_side - cells - c0 // 4, r0 // 4, feature_side - cells - r0 // 4))
            for w, (_, r0, c0) in enumerate(keys)])[sample_window]
        # the rotated features only on the patch around where each cell rotates to, its Q only there
        centre = (self.rotated_location(rotations, rows, cols, crop, 2 * feature_side) + 0.5) / 2 - 0.5
        patch = 2 * PATCH_RADIUS + 1
        corners = (torch.round(centre) - PATCH_RADIUS).clamp(0, feature_side - patch).long().tolist()
        grids, index_list = self.rotation_grids(feature_side), index.tolist()
        rotated = sample(features, torch.stack([grids[index_list[k], r0: r0 + patch, c0: c0 + patch]
                                                for k, (c0, r0) in enumerate(corners)]))
        # the stem on the rotated 8 mm input under the patch: stem cell f reads its pixels 2f-1..2f+2, so one
        # cell of margin on each side (kept inside the square, whose zero border the full pass sees too)
        half = F.avg_pool2d(padded, 2)[image]
        half_side, span = half.shape[-1], 2 * (patch + 2)
        half_grids = self.rotation_grids(half_side)
        starts = [(min(max(0, 2 * (r0 - 1)), half_side - span), min(max(0, 2 * (c0 - 1)), half_side - span))
                  for c0, r0 in corners]
        stem = self._stem(sample(half, torch.stack([half_grids[index_list[k], hr: hr + span, hc: hc + span]
                                                    for k, (hr, hc) in enumerate(starts)])))
        stem = torch.stack([stem[k, :, r0 - hr // 2: r0 - hr // 2 + patch, c0 - hc // 2: c0 - hc // 2 + patch]
                            for k, ((c0, r0), (hr, hc)) in enumerate(zip(corners, starts))])
        q_patch = self._heads_q(torch.cat([rotated, stem], 1), index, None)
        q_side, q_patch_side = 2 * feature_side, 2 * patch  # Q's sub-cells
        q_rotated = torch.stack([
            F.pad(q_patch[k], (2 * c0, q_side - q_patch_side - 2 * c0, 2 * r0, q_side - q_patch_side - 2 * r0))
            for k, (c0, r0) in enumerate(corners)])
        return self.read_cells(q_rotated, index_list, rows, cols, crop)
