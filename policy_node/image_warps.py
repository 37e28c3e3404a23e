"""The image warps of the Q network: rotating maps about their centre, padding them to a square every rotation
fits in, and upsampling only the cells a crop needs. Torch, bilinear, always in fp32 (also under bf16
autocast: sampling grids stay exact)."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F


def rotation_matrices(angles: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """(N, 2, 3) affine_grid matrices that sample input pixel c + R(angle) (u - c) for output pixel u.

    affine_grid works in normalised coordinates (x along columns, y along rows, each in [-1, 1]); the
    aspect factors keep the rotation a true rotation in pixel units for non-square images.
    """
    cos, sin = torch.cos(angles), torch.sin(angles)
    theta = torch.zeros(angles.shape[0], 2, 3, dtype=angles.dtype, device=angles.device)
    theta[:, 0, 0] = cos
    theta[:, 0, 1] = -sin * (height / width)
    theta[:, 1, 0] = sin * (width / height)
    theta[:, 1, 1] = cos
    return theta


def rotation_grid(angles: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """(N, H, W, 2) grid_sample grid of rotate() for each angle (fp32, also under bf16 autocast)."""
    # affine_grid is a matmul: under CPU autocast it would come out bf16, and a grid cached then stays bf16
    with torch.autocast(device_type=angles.device.type, enabled=False):
        theta = rotation_matrices(angles.float(), height, width)
        return F.affine_grid(theta, [angles.shape[0], 1, height, width], align_corners=False)


def sample(images: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
    """Bilinear grid_sample with zeros outside, always in fp32 (also under bf16 autocast)."""
    with torch.autocast(device_type=images.device.type, enabled=False):  # sampling grids stay exact (fp32)
        return F.grid_sample(images.float(), grid, mode="bilinear", padding_mode="zeros", align_corners=False)


def rotate(images: torch.Tensor, angles: torch.Tensor) -> torch.Tensor:
    """Rotate each image of (N, C, H, W) about its centre: out(u) = in(c + R(angle) (u - c)).

    Content at offset p in the input appears at offset R(-angle) p: an edge along `angle` ends up along +col.
    Bilinear, zeros outside, always in fp32 (also under bf16 autocast).
    """
    with torch.autocast(device_type=images.device.type, enabled=False):
        return sample(images, rotation_grid(angles, *images.shape[2:]))


def padded_side(height: int, width: int, multiple: int = 4) -> int:
    """Smallest square side >= the diagonal, a multiple of `multiple`, with the same parity offsets."""
    side = math.ceil(math.hypot(height, width) / multiple) * multiple
    return side


def upsample_source(low_size: tuple[int, int], scale: int, crop: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
    """(r0, r1, c0, c1): the low-resolution cells `upsample_crop` reads for `crop` (those under it, plus one
    cell of margin so no output pixel sees the edge clamping)."""
    top, left, height, width = crop
    low_h, low_w = low_size
    r0, c0 = max(0, top // scale - 1), max(0, left // scale - 1)
    r1, c1 = min(low_h, -(-(top + height) // scale) + 1), min(low_w, -(-(left + width) // scale) + 1)
    return r0, r1, c0, c1


def upsample_crop(q: torch.Tensor, scale: int, crop: tuple[int, int, int, int],
                  source: tuple[int, int, int, int] | None = None) -> torch.Tensor:
    """Bilinear x`scale` upsampling of q, cropped to (top, left, height, width) at the upsampled scale.

    Only the low-resolution cells under the crop (`upsample_source`) are upsampled: identical to upsampling
    everything and cropping, at half the cost. With `source`, q holds just those cells, already cut out.
    """
    top, left, height, width = crop
    if source is None:
        source = upsample_source(q.shape[2:], scale, crop)
        q = q[:, :, source[0]:source[1], source[2]:source[3]]
    r0, _, c0, _ = source
    up = F.interpolate(q, scale_factor=scale, mode="bilinear", align_corners=False)
    dr, dc = top - r0 * scale, left - c0 * scale
    return up[:, :, dr: dr + height, dc: dc + width]
