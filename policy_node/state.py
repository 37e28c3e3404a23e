"""The policy's observation: colour + depth heightmaps (and an optional target mask), its network
input, and its compressed form for the replay memory.

Compression (<= 100 KB per state; a rendered 224x224 tabletop scene takes 10-40 KB):

- colour: (H, W, 3) uint8 as a lossless PNG; when the state would exceed MAX_STATE_BYTES (a noisy
  camera image), the colour is stored as a JPEG of quality 95 instead (mean error about 1 grey level);
- depth: heights in units of 0.1 mm as uint16 PNG (lossless to 0.05 mm; heights above 6.5534 m clip),
  65535 = NaN (empty cell);
- target mask (optional): (H, W) bool as a PNG of 0/255.

Decoding only parses PNG data (cv2.imdecode); nothing in a stored state can execute code.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

DEPTH_UNIT_M = 1e-4  # uint16 depth quantum: 0.1 mm
DEPTH_NAN_CODE = 65535
DEPTH_MAX_CODE = 65534
PNG_LEVEL = 3  # zlib level: fast to write, within a few % of level 9 on heightmaps
JPEG_QUALITY = 95
MAX_STATE_BYTES = 100_000  # budget per stored experience (docs/performance.md)

# Network input normalisation: colour to about [-2, 2]; depth in units of 3 cm (VPG's depth std) so an
# empty cell and the zero padding around rotated inputs both read as the bare table (0).
COLOR_MEAN = 0.5
COLOR_STD = 0.25
DEPTH_SCALE_M = 0.03
DEPTH_CLIP_M = 0.3  # heights above this are sensor junk for a tabletop


class StateFormatError(ValueError):
    """A stored or received state cannot be read as heightmaps of the expected shape."""


@dataclass(frozen=True, eq=False)
class Observation:
    """One state s: colour (H, W, 3) uint8 RGB, depth (H, W) float32 metres above z_min (NaN = empty),
    optional target mask (H, W) bool (the cells of the target-shaped objects, targeted mode)."""

    color: np.ndarray
    depth: np.ndarray
    mask: np.ndarray | None = None
    stamp_ns: int = 0

    def __post_init__(self) -> None:
        color, depth = np.asarray(self.color), np.asarray(self.depth)
        if color.ndim != 3 or color.shape[2] != 3 or color.dtype != np.uint8:
            raise StateFormatError(f"colour heightmap must be (H, W, 3) uint8, got {color.shape} {color.dtype}")
        if depth.shape != color.shape[:2]:
            raise StateFormatError(f"depth heightmap {depth.shape} does not match colour {color.shape[:2]}")
        object.__setattr__(self, "color", color)
        object.__setattr__(self, "depth", depth.astype(np.float32, copy=False))
        if self.mask is not None:
            mask = np.asarray(self.mask).astype(bool, copy=False)
            if mask.shape != depth.shape:
                raise StateFormatError(f"target mask {mask.shape} does not match depth {depth.shape}")
            object.__setattr__(self, "mask", mask)

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.depth.shape)


def input_channels(use_target_mask: bool) -> int:
    """3 colour + 1 depth (+ 1 target mask)."""
    return 5 if use_target_mask else 4


def to_input(obs: Observation, use_target_mask: bool = False) -> torch.Tensor:
    """(C, H, W) float32 network input: normalised colour, depth (NaN -> 0), optional mask."""
    color = torch.from_numpy(np.ascontiguousarray(obs.color)).permute(2, 0, 1).float()
    color = (color / 255.0 - COLOR_MEAN) / COLOR_STD
    depth = np.nan_to_num(obs.depth, nan=0.0, posinf=0.0, neginf=0.0)
    depth = torch.from_numpy(np.clip(depth, 0.0, DEPTH_CLIP_M) / DEPTH_SCALE_M).float()[None]
    channels = [color, depth]
    if use_target_mask:
        mask = obs.mask if obs.mask is not None else np.zeros(obs.shape, dtype=bool)
        channels.append(torch.from_numpy(mask.astype(np.float32))[None])
    return torch.cat(channels, 0)


def batch_inputs(observations, use_target_mask: bool = False) -> torch.Tensor:
    """(N, C, H, W) from a sequence of observations."""
    return torch.stack([to_input(obs, use_target_mask) for obs in observations], 0)


# -- compression -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class EncodedState:
    """PNG bytes of one state (mask empty when there is none)."""

    color: bytes
    depth: bytes
    mask: bytes = b""
    stamp_ns: int = 0

    @property
    def nbytes(self) -> int:
        return len(self.color) + len(self.depth) + len(self.mask)


def depth_to_code(depth: np.ndarray) -> np.ndarray:
    """Metres -> uint16 codes of 0.1 mm (NaN -> 65535; negative -> 0)."""
    finite = np.isfinite(depth)
    code = np.zeros(depth.shape, dtype=np.uint16)
    scaled = np.clip(np.round(np.where(finite, depth, 0.0) / DEPTH_UNIT_M), 0, DEPTH_MAX_CODE)
    code[finite] = scaled[finite].astype(np.uint16)
    code[~finite] = DEPTH_NAN_CODE
    return code


def code_to_depth(code: np.ndarray) -> np.ndarray:
    depth = code.astype(np.float32) * np.float32(DEPTH_UNIT_M)
    depth[code == DEPTH_NAN_CODE] = np.nan
    return depth


def _png(array: np.ndarray) -> bytes:
    ok, buffer = cv2.imencode(".png", array, [cv2.IMWRITE_PNG_COMPRESSION, PNG_LEVEL])
    if not ok:
        raise StateFormatError(f"PNG encoding failed for array {array.shape} {array.dtype}")
    return buffer.tobytes()


def _unpng(data: bytes, what: str) -> np.ndarray:
    if not data:
        raise StateFormatError(f"{what}: no data")
    array = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if array is None:
        raise StateFormatError(f"{what}: not a readable PNG ({len(data)} bytes)")
    return array


def encode_state(obs: Observation, max_bytes: int = MAX_STATE_BYTES) -> EncodedState:
    # cv2 thinks in BGR; we store the RGB array as is and decode it as is, so no channel swap happens.
    mask = _png(obs.mask.astype(np.uint8) * 255) if obs.mask is not None else b""
    depth = _png(depth_to_code(obs.depth))
    color = _png(obs.color)
    if len(color) + len(depth) + len(mask) > max_bytes:
        ok, buffer = cv2.imencode(".jpg", np.ascontiguousarray(obs.color), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if ok and buffer.size < len(color):
            color = buffer.tobytes()
    return EncodedState(color, depth, mask, int(obs.stamp_ns))


def decode_state(enc: EncodedState) -> Observation:
    color = _unpng(enc.color, "colour heightmap")
    depth = _unpng(enc.depth, "depth heightmap")
    if color.ndim != 3 or color.shape[2] != 3 or color.dtype != np.uint8:
        raise StateFormatError(f"stored colour heightmap is {color.shape} {color.dtype}, expected (H, W, 3) uint8")
    if depth.dtype != np.uint16 or depth.shape != color.shape[:2]:
        raise StateFormatError(f"stored depth heightmap is {depth.shape} {depth.dtype}, expected {color.shape[:2]} uint16")
    mask = None
    if enc.mask:
        raw = _unpng(enc.mask, "target mask")
        if raw.shape != depth.shape:
            raise StateFormatError(f"stored target mask is {raw.shape}, expected {depth.shape}")
        mask = raw > 127
    return Observation(color, code_to_depth(depth), mask, enc.stamp_ns)
