"""Pixel-wise Q network: Q maps for grasp and push at every heightmap cell and 16 rotations.

After Zeng et al. 2018 (VPG), with a small trunk instead of four DenseNet-121s so a full decision runs
in tens of milliseconds on 2 CPU threads (the reference takes ~30 s on the same CPU).

Pipeline for an input x (N, C, H, W) and a rotation index per image:

1. `avg_pool` by `input_downsample` (default 2: 2 mm -> 4 mm cells), then zero-pad to a square of side
   P >= the diagonal, so no cell leaves the frame in any rotation (zeros read as bare table; see
   `state.to_input`).
2. Rotate each image into its action frame: x_i(u) = x(c + R(theta_i) (u - c)), with c the image centre,
   u = (col, row) pixel offsets and R the +yaw rotation (see `geometry`). An object edge lying along world
   yaw theta_i lies along +col in x_i: in its own frame the network always grasps (closes the fingers) and
   pushes along +col, and rotation index i evaluates the world yaw theta_i = i * 2 pi / num_rotations.
3. Trunk: two stride-2 convolutions (kernel 4, so cell centres stay aligned: no per-rotation drift),
   residual blocks at 1/4 of the rotated input, then one head per primitive that upsamples to 1/2 and
   adds a skip connection from the first layer. Output (N, 2, P/2, P/2), channel order
   `cell_contract.names.PRIMITIVES` = (grasp, push).
4. Rotate back by -theta_i, so cell (r, c) of the result is the world cell (r, c), upsample bilinearly to
   the input resolution and crop the padding: (N, 2, H, W).

`q_maps(x)` runs all rotations of one image as one batch and returns (2, R, H, W);
`forward(x, rotations)` evaluates chosen rotations; `executed_q(x, rotations, rows, cols)` gives Q at one cell
per image, running the trunk only on the window of the rotated input that cell depends on (training: the
loss sees only the executed pixel, so its value and gradients are those of the full map, at a sixth of
the cost).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from .actions import NUM_ROTATIONS
from .image_warps import padded_side, rotation_grid, rotation_matrices, sample, upsample_crop, upsample_source


NETWORK_PRESETS = ("narrow", "shared", "separable", "small", "large")


@dataclass(frozen=True)
class NetworkConfig:
    """Architecture hyper-parameters (stored in checkpoints; a checkpoint only loads into the same)."""

    in_channels: int = 4  # 3 colour + 1 depth; 5 with the target mask (targeted mode)
    num_rotations: int = NUM_ROTATIONS
    num_primitives: int = 2
    width: int = 32  # channels of the first layer; the trunk runs at 2 * width
    res_blocks: int = 1
    input_downsample: int = 2  # 1 = full resolution (a GPU trunk), 2 = 4 mm cells (CPU default)
    # what is rotated into each rotation's action frame: 'input' (the heightmaps; the trunk runs once per
    # rotation, this module) or 'features' (the trunk runs once per state, its 1/4-resolution features are
    # rotated and only the heads run per rotation: policy_node.shared_trunk)
    rotate: str = "input"
    # rotate 'input' only: every convolution but the first and the 1x1s depthwise-separable (preset 'separable')
    separable: bool = False

    @staticmethod
    def preset(name: str, in_channels: int = 4, num_rotations: int = NUM_ROTATIONS) -> NetworkConfig:
        """'narrow' (the CPU default: the trunk once per rotation at half the channels, 1.08 GMAC a decision),
        'shared' (the trunk once per state, 0.45 GMAC), 'separable' (depthwise-separable, 0.87 GMAC), 'small' (the trunk once per
        rotation, 4.10 GMAC) or 'large' (GPU)."""
        if name == "shared":
            return NetworkConfig(in_channels, num_rotations, rotate="features")
        if name == "small":
            return NetworkConfig(in_channels, num_rotations)
        if name == "narrow":
            return NetworkConfig(in_channels, num_rotations, width=16)
        if name == "separable":
            return NetworkConfig(in_channels, num_rotations, separable=True)
        if name == "large":
            return NetworkConfig(in_channels, num_rotations, width=64, res_blocks=3, input_downsample=1)
        raise ValueError(f"unknown network preset {name!r} ({', '.join(NETWORK_PRESETS)})")

    def __post_init__(self) -> None:
        if self.rotate not in ("input", "features"):
            raise ValueError(f"rotate must be 'input' or 'features', got {self.rotate!r}")

    def to_dict(self) -> dict:
        return asdict(self)


def conv(in_channels: int, out_channels: int, kernel: int, stride: int = 1, padding: int = 0,
         separable: bool = False) -> nn.Module:
    """A convolution, or with `separable` its depthwise-separable form: a depthwise convolution of the same
    kernel, stride and padding (so the same cells and receptive field) and a 1x1 pointwise one."""
    if not separable or kernel == 1:
        return nn.Conv2d(in_channels, out_channels, kernel, stride=stride, padding=padding)
    return nn.Sequential(nn.Conv2d(in_channels, in_channels, kernel, stride=stride, padding=padding, groups=in_channels),
                         nn.Conv2d(in_channels, out_channels, 1))


class ResidualBlock(nn.Module):
    def __init__(self, channels: int, separable: bool = False) -> None:
        super().__init__()
        self.conv1 = conv(channels, channels, 3, padding=1, separable=separable)
        self.conv2 = conv(channels, channels, 3, padding=1, separable=separable)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(x + self.conv2(F.relu(self.conv1(x), inplace=True)), inplace=True)


class Trunk(nn.Module):
    """Fully convolutional: (N, C, P, P) -> (N, num_primitives, P/2, P/2)."""

    def __init__(self, cfg: NetworkConfig) -> None:
        super().__init__()
        w = cfg.width
        self.num_primitives = cfg.num_primitives
        self.down1 = nn.Conv2d(cfg.in_channels, w, 4, stride=2, padding=1)  # 1/2
        sep = cfg.separable
        self.down2 = conv(w, 2 * w, 4, stride=2, padding=1, separable=sep)  # 1/4
        self.blocks = nn.Sequential(*[ResidualBlock(2 * w, sep) for _ in range(cfg.res_blocks)])
        self.head_coarse = nn.ModuleList([conv(2 * w, w, 3, padding=1, separable=sep) for _ in range(cfg.num_primitives)])
        self.skip = nn.Conv2d(w, w * cfg.num_primitives, 1)  # the fine skip of every head, in one conv
        self.head_out = nn.ModuleList([nn.Conv2d(w, 1, 1) for _ in range(cfg.num_primitives)])
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, nonlinearity="relu")
                nn.init.zeros_(module.bias)
        for out in self.head_out:  # start near Q = 0 everywhere
            nn.init.normal_(out.weight, std=1e-3)

    @property
    def receptive_radius(self) -> int:
        """Input pixels (at the trunk's input resolution) on either side of an output cell's centre that can
        reach it. Output cell f (at 1/2) sees input pixels 2f-1..2f+2 through the skip, and through the
        coarse path the coarse cells f/2 +- 1 (upsampling), +- 1 (head), +- 2 per residual block, each of
        which sees input pixels 4c-3..4c+6 (two kernel-4 stride-2 convolutions): 2f - 11 - 8 rb .. 2f + 14 + 8 rb.
        """
        return 15 + 8 * len(self.blocks)

    def forward(self, x: torch.Tensor, heads: tuple[int, ...] | None = None) -> torch.Tensor:
        """(N, primitives, P/2, P/2); with `heads`, only those primitives' channels, in that order."""
        fine = F.relu(self.down1(x), inplace=True)
        coarse = self.blocks(F.relu(self.down2(fine), inplace=True))
        # each head's share of the skip as its own convolution: adding a channel slice of one channels-last
        # output strides through memory (the same values, 0.75-0.94x the time of the heads)
        skip_weights = self.skip.weight.chunk(self.num_primitives, dim=0)
        skip_biases = self.skip.bias.chunk(self.num_primitives, dim=0)
        outs = []
        for k in range(self.num_primitives) if heads is None else heads:
            head, weight, bias, out = self.head_coarse[k], skip_weights[k], skip_biases[k], self.head_out[k]
            up = F.interpolate(head(coarse), scale_factor=2, mode="bilinear", align_corners=False)
            outs.append(out(F.relu(up.add_(F.conv2d(fine, weight, bias)), inplace=True)))
        return torch.cat(outs, 1)


class RotationQNetwork(nn.Module):
    """What every pixel-wise Q network here shares: the rotation indices and their cached sampling grids,
    the preparation of an input (downsample, pad to the square that is rotated), the way a world cell is
    found in a rotated map and read back from it, and Q maps of every rotation built from `_every_rotation`.

    Subclasses: `PixelQNetwork` (the input rotated, the trunk run once per rotation) and
    `policy_node.shared_trunk.SharedTrunkQNetwork` (the trunk once per state, its features rotated).
    """

    # heightmap cells per cell of the map that is rotated back (the trunk's output), per input cell
    output_stride = 2

    def __init__(self, cfg: NetworkConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.register_buffer(
            "angles",
            torch.arange(cfg.num_rotations, dtype=torch.float32) * (2.0 * math.pi / cfg.num_rotations),
            persistent=False,
        )
        # rotation_grid of every rotation index, by (direction, side, device): affine_grid's batched matrix
        # product cost as much as the grid_sample itself, for grids that never change
        self._grids: dict[tuple, torch.Tensor] = {}

    def rotation_grids(self, side: int, back: bool = False) -> torch.Tensor:
        """(num_rotations, side, side, 2): rotation_grid of every rotation index's angle (its negative with
        `back`) on a square of `side`, computed once; the same values as computing them afresh."""
        key = (back, side, self.angles.device)
        grids = self._grids.get(key)
        if grids is None:
            with torch.inference_mode(False), torch.no_grad():  # usable by later training passes too
                grids = rotation_grid(-self.angles if back else self.angles, side, side)
            self._grids[key] = grids
        return grids

    def grids_at(self, side: int, index: torch.Tensor, back: bool = False) -> torch.Tensor:
        """rotation_grids(side, back)[index]; for every rotation in order (a decision's one state) the cached
        grids themselves, without gathering a copy of them."""
        grids = self.rotation_grids(side, back)
        if index.shape == (grids.shape[0],) and torch.equal(index, torch.arange(grids.shape[0], device=index.device)):
            return grids
        return grids[index]

    def _rotation_indices(self, rotations: torch.Tensor) -> torch.Tensor:
        return rotations.to(self.device).long() % self.cfg.num_rotations

    @property
    def device(self) -> torch.device:
        return self.angles.device

    def _check(self, x: torch.Tensor) -> None:
        if x.ndim != 4 or x.shape[1] != self.cfg.in_channels:
            raise ValueError(f"input must be (N, {self.cfg.in_channels}, H, W), got {tuple(x.shape)}")
        if x.shape[2] < 4 or x.shape[3] < 4:
            raise ValueError(f"heightmap {x.shape[2]}x{x.shape[3]} is too small")

    def prepare(self, x: torch.Tensor) -> tuple[torch.Tensor, tuple[int, int, int, int]]:
        """Downsample and zero-pad x (N, C, H, W) to the square (N, C, P, P) that is rotated.

        A grid whose sides are not multiples of 2 * input_downsample is first padded at the bottom and
        right (the rotation centre moves with it, which is harmless: the same centre rotates back).
        """
        self._check(x)
        height, width = x.shape[2:]
        down = self.cfg.input_downsample
        step = 2 * down
        if height % step or width % step:
            x = F.pad(x, (0, (-width) % step, 0, (-height) % step))
        small = F.avg_pool2d(x, down) if down > 1 else x
        h, w = small.shape[2:]
        side = padded_side(h, w)
        top, left = (side - h) // 2, (side - w) // 2
        padded = F.pad(small, (left, side - w - left, top, side - h - top))
        return padded, (top * down, left * down, height, width)

    @property
    def output_scale(self) -> int:
        """Heightmap cells per cell of the map that is rotated back and upsampled."""
        return self.output_stride * self.cfg.input_downsample

    def rotated_location(self, rotations: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor,
                         crop: tuple[int, int, int, int], side: int) -> torch.Tensor:
        """(N, 2): (col, row) in the cells of a rotated map of `side` (the square rotated back) where heightmap
        cell (rows[n], cols[n]) lies in rotation rotations[n]'s action frame: by the very affine map that
        rotating back samples with."""
        angles = self.angles[self._rotation_indices(rotations)]
        scale = self.output_scale
        top, left = crop[0], crop[1]
        u = (cols.to(angles).float() + left + 0.5) / scale - 0.5  # the world-aligned map, pixel coordinates
        v = (rows.to(angles).float() + top + 0.5) / scale - 0.5
        normalised = torch.stack([(2 * u + 1) / side - 1, (2 * v + 1) / side - 1, torch.ones_like(u)], 1)
        sampled = torch.bmm(rotation_matrices(-angles.float(), side, side), normalised[:, :, None])[:, :, 0]
        return ((sampled + 1) * side - 1) / 2

    def read_cells(self, rotated_q: torch.Tensor, index: list[int], rows: torch.Tensor, cols: torch.Tensor,
                   crop: tuple[int, int, int, int]) -> torch.Tensor:
        """(N, primitives): Q at heightmap cell (rows[n], cols[n]) of rotated_q[n], a map in rotation index[n]'s
        action frame: rotated back and upsampled only where that one cell reads (the same value as rotating
        back and upsampling the whole map)."""
        side, scale = rotated_q.shape[-1], self.output_scale
        back = self.rotation_grids(side, back=True)
        top, left = crop[0], crop[1]
        cells = []
        for k, (r, c) in enumerate(zip(rows.tolist(), cols.tolist())):
            cell = (top + int(r), left + int(c), 1, 1)
            source = upsample_source((side, side), scale, cell)
            low = sample(rotated_q[k: k + 1], back[index[k]: index[k] + 1, source[0]: source[1], source[2]: source[3]])
            cells.append(upsample_crop(low, scale, cell, source)[0, :, 0, 0])
        return torch.stack(cells)

    def _every_rotation(self, padded: torch.Tensor, crop: tuple[int, int, int, int],
                        heads: tuple[int, ...] | None = None) -> torch.Tensor:
        """(N * R, primitives or len(heads), H, W): Q maps of every rotation of each prepared image, image-major."""
        raise NotImplementedError

    def executed_q(self, x: torch.Tensor | None, rotations: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor,
                   images: torch.Tensor | None = None,
                   prepared: tuple[torch.Tensor, tuple[int, int, int, int]] | None = None,
                   windowed: bool = True) -> torch.Tensor:
        """(N, num_primitives): Q of image x[images[n]] (default x[n]) at rotation rotations[n] and heightmap
        cell (rows[n], cols[n]); `images` lets samples of one state share its preparation. `prepared`: what
        `prepare(x)` returns, when the caller kept it (x is then unused and may be None). `windowed=False`
        runs the whole maps and picks the cells (the reference the window is checked against).

        The same values as forward(x, rotations)[n, :, rows[n], cols[n]], and the same gradients: each
        subclass's `_windowed_q` runs only the part of the network that cell depends on (its docstring says
        why that part suffices), on a window of `window_side()`; a network that cannot say runs it all.
        """
        padded, crop = prepared if prepared is not None else self.prepare(x)
        n = padded.shape[0] if images is None else images.shape[0]
        if rotations.shape != (n,) or rows.shape != (n,) or cols.shape != (n,):
            raise ValueError(f"need one rotation, row and col per sample for {n} samples")
        image = torch.arange(n) if images is None else images.cpu().long()
        window = self.window_side()
        if not windowed or window is None or window >= padded.shape[-1]:
            q = self.rotated_q(padded[image.to(padded.device)], crop, rotations)
            return q[torch.arange(n, device=q.device), :, rows.to(q.device).long(), cols.to(q.device).long()]
        return self._windowed_q(padded, crop, image, rotations, rows, cols, window)

    def window_side(self) -> int | None:
        """Side of the window `_windowed_q` runs on (None: unknown, run the whole maps)."""
        return None

    def forward(self, x: torch.Tensor, rotations: torch.Tensor) -> torch.Tensor:
        """Q maps (N, num_primitives, H, W) of image x[n] at rotation index rotations[n]."""
        if rotations.shape != (x.shape[0],):
            raise ValueError(f"need one rotation per image: {tuple(rotations.shape)} for {x.shape[0]} images")
        padded, crop = self.prepare(x)
        return self.rotated_q(padded, crop, rotations)

    def q_maps(self, x: torch.Tensor, heads: tuple[int, ...] | None = None) -> torch.Tensor:
        """All rotations of one image x (1, C, H, W) or (C, H, W) -> (num_primitives, R, H, W).

        `heads`: compute only those primitives (a grasp-only agent never reads the push maps); the others'
        maps are -inf, the value of an invalid action.
        """
        if x.ndim == 3:
            x = x[None]
        if x.shape[0] != 1:
            raise ValueError("q_maps takes one image; use forward() for batches")
        r = self.cfg.num_rotations
        padded, crop = self.prepare(x)
        q = self._every_rotation(padded, crop, heads)
        if heads is not None:
            full = q.new_full((r, self.cfg.num_primitives, *q.shape[2:]), -math.inf)
            full[:, list(heads)] = q
            q = full
        return q.transpose(0, 1)

    def q_maps_many(self, x: torch.Tensor, state_per_pass: bool = False) -> torch.Tensor:
        """All rotations of N images x (N, C, H, W) -> (N, num_primitives, R, H, W), in one pass, or with
        `state_per_pass` one image's R rotations per pass (as q_maps: the same values)."""
        if state_per_pass:
            return torch.stack([self.q_maps(x[k: k + 1]) for k in range(x.shape[0])])
        n, r = x.shape[0], self.cfg.num_rotations
        padded, crop = self.prepare(x)
        q = self._every_rotation(padded, crop)
        return q.view(n, r, *q.shape[1:]).transpose(1, 2)


class PixelQNetwork(RotationQNetwork):
    """Q(s, primitive, rotation, row, col) for every cell, the input rotated into each rotation's action frame
    and the trunk run on each; see the module docstring for the geometry."""

    def __init__(self, cfg: NetworkConfig = NetworkConfig(), trunk: nn.Module | None = None) -> None:
        super().__init__(cfg)
        self.trunk = trunk if trunk is not None else Trunk(cfg)

    def rotated_q(self, padded: torch.Tensor, crop: tuple[int, int, int, int], rotations: torch.Tensor,
                  heads: tuple[int, ...] | None = None) -> torch.Tensor:
        """Q maps (N, num_primitives, H, W) of prepared images at the given rotation indices (with `heads`,
        (N, len(heads), H, W): only those primitives)."""
        index = self._rotation_indices(rotations)
        rotated = sample(padded, self.grids_at(padded.shape[-1], index)).contiguous(memory_format=torch.channels_last)
        if heads is None:
            q = self.trunk(rotated)  # (N, primitives, P/2, P/2) in each image's action frame
        elif isinstance(self.trunk, Trunk):
            q = self.trunk(rotated, heads)
        else:
            q = self.trunk(rotated)[:, list(heads)]
        q = sample(q.contiguous(), self.grids_at(q.shape[-1], index, back=True))  # back to world-aligned cells
        return upsample_crop(q, self.output_scale, crop)

    def _every_rotation(self, padded, crop, heads=None):
        n, r = padded.shape[0], self.cfg.num_rotations
        rotations = torch.arange(r, device=padded.device).repeat(n)
        return self.rotated_q(padded.expand(r, -1, -1, -1) if n == 1 else padded.repeat_interleave(r, dim=0),
                              crop, rotations, heads)

    def _windowed_q(self, padded: torch.Tensor, crop: tuple[int, int, int, int], image: torch.Tensor,
                    rotations: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor, window: int) -> torch.Tensor:
        """executed_q on windows: that cell reads the trunk's output at a few cells around where it rotates to
        (bilinear rotation back, bilinear upsampling), and those read the rotated input only within the
        trunk's receptive radius. So the trunk runs on that window alone, aligned to the trunk's stride and
        kept inside the padded square (whose zero border the full pass also sees); everything outside it is
        left at zero and reaches no used value."""
        padded = padded[image]
        side = padded.shape[-1]
        index = self._rotation_indices(rotations)
        out_side = side // 2
        centre = self.rotated_location(rotations, rows, cols, crop, out_side)  # (col, row) in trunk output cells
        stride = 4
        centre_input = 2 * centre + 0.5  # the same place in rotated-input pixels
        starts = torch.round((centre_input - window / 2) / stride) * stride
        starts = starts.clamp(0, side - window).long().tolist()
        # grid_sample computes each output pixel from its grid point alone, so sampling only the window's grid
        # points gives the window of the whole rotated image, bit for bit, at a sixth of the work
        grids, index = self.rotation_grids(side), index.tolist()
        pieces = sample(padded, torch.stack([grids[index[k], r0: r0 + window, c0: c0 + window]
                                             for k, (c0, r0) in enumerate(starts)]))
        q_window = self.trunk(pieces.contiguous(memory_format=torch.channels_last))
        half = window // 2
        full = torch.stack([
            F.pad(q_window[k], (c0 // 2, out_side - half - c0 // 2, r0 // 2, out_side - half - r0 // 2))
            for k, (c0, r0) in enumerate(starts)])
        return self.read_cells(full, index, rows, cols, crop)  # likewise: only the cells the upsampling reads

    def window_side(self) -> int | None:
        """Side of the rotated-input window executed_q runs the trunk on (None: unknown trunk, run it all)."""
        radius = getattr(self.trunk, "receptive_radius", None)
        if radius is None:
            return None
        # the executed cell reads trunk cells within 1 (upsampling) + sqrt(2) (rotation back) of its centre,
        # 2 input pixels each; plus the radius, the rounding of the start to the stride (2) and a pixel of slack
        needed = 2 * 3 + radius + 2 + 1
        return 8 * math.ceil(2 * needed / 8)
