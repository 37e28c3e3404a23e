"""Shape identification on the heightmaps, and the target mask the policy is conditioned on (pure torch).

The identifier is a small fully-convolutional network that labels every heightmap cell with one of
`CLASSES` = ("background",) + cell_contract.shapes.SHAPES from the colour and depth heightmaps:

    input (4, H, W): colour and depth normalised as the policy's own input (`state.py`); with
           `inputs="depth"` the network reads the depth channel only, so no colour can decide a label
           (colours carry no signal once every object may wear any colour: `random_colours`)
    stem   3x3 conv, stride 2 -> `stem_width` channels at 1/2 resolution (4 mm cells)
    down   3x3 conv, stride 2 -> `trunk_width` channels at 1/4 (8 mm cells)
    context one residual 3x3 conv per entry of `dilations` (1, 2, 4): the receptive field reaches about
           +-7 cm, one object and its neighbours, so the shape of the whole object decides every cell
    head   1x1 conv to class logits at 1/4, upsampled to 1/2 and added to a 1x1 conv of the stem (sharper
           edges), upsampled bilinearly to (H, W)

About 33 k parameters; a 224 x 224 target mask costs about 10 ms on one thread of this (shared) 2-core
CPU. Larger variants (IdentifierConfig): more stem convolutions, a stage at 1/8 resolution (16 mm cells, its
own residual context convolutions, added back into the 1/4 features: more context per FLOP), batch norm, and
`symmetries`: the class logits averaged over up to 8 turned / mirrored copies of the heightmap (exact for
an orthographic top-down map; each copy costs one forward pass). Any H, W works (fully convolutional),
but the weights only mean something at the 2 mm cells they were trained on.

Blob labels: `blob_labels(class_map, object_ids)` gives each object (ground truth, for scoring) the
majority class of its cells. `target_mask` has no ground truth: it keeps the connected components of the
cells labelled with the target shape, dropping fragments smaller than `min_blob_cells` (label noise at
object edges, parts of neighbours), so the mask is made of whole objects, not speckles.

Files (`save_identifier` / `load_identifier`): one torch file holding the format tag, the class names,
the architecture, the weights and JSON metadata (training protocol, held-out accuracy). It is written to a
temporary name and renamed into place; it is read with `torch.load(weights_only=True)`, so a file cannot
run code, and a corrupt, truncated, foreign or mismatched file raises `IdentifierError` saying why.

`TargetConditioner` builds the policy's observations in targeted mode: colour, depth and the target mask
of the identifier (the 5th network input channel), or an all-zero mask when it cannot (no target, no
identifier, the identifier failed): see msgs_doc/policy_node.md, "Targeted mode".
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from cell_contract.files import atomic_write
from cell_contract.shapes import SHAPES

from .payloads import config_from_dict, load_payload
from .state import COLOR_MEAN, COLOR_STD, DEPTH_CLIP_M, DEPTH_SCALE_M, Observation

CLASSES = ("background",) + SHAPES
BACKGROUND = 0
IDENTIFIER_FORMAT = "grasp_cell.shape_identifier/1"
# What the segmenter reads: all four channels, or the depth heightmap alone (geometry only)
IDENTIFIER_INPUTS = ("colour_depth", "depth")
DEPTH_CHANNEL = 3  # of identifier_input


# A targeted model directory carries the identifier its mask channel was trained with under this name
BUNDLED_IDENTIFIER_FILE = "identifier.pt"


def bundled_identifier(model: str | os.PathLike) -> Path | None:
    """The identifier file shipped beside a model (a model directory, or the .pt file in one), or None."""
    model = Path(model).expanduser()
    candidate = (model if model.is_dir() else model.parent) / BUNDLED_IDENTIFIER_FILE
    return candidate if candidate.is_file() else None


class IdentifierError(ValueError):
    """An identifier file is missing, corrupt, truncated, foreign or does not fit this code."""


def class_index(shape: str) -> int:
    """Index of `shape` in CLASSES (ValueError for an unknown name)."""
    if shape not in SHAPES:
        raise ValueError(f"unknown shape {shape!r}; known: {', '.join(SHAPES)}")
    return CLASSES.index(shape)


@dataclass(frozen=True)
class IdentifierConfig:
    """Architecture and post-processing; stored in the file, so a file rebuilds its own network."""

    stem_width: int = 16  # channels at 1/2 resolution
    trunk_width: int = 32  # channels at 1/4 resolution
    dilations: tuple[int, ...] = (1, 2, 4)  # one residual context convolution each
    inputs: str = "colour_depth"  # one of IDENTIFIER_INPUTS: what the network reads of identifier_input
    stem_convs: int = 1  # 3x3 convolutions at 1/2 resolution (the first has stride 2)
    # a stage at 1/8 resolution (16 mm cells; 0 = none): stride-2 conv to `deep_width` channels, one residual
    # context convolution per entry of `deep_dilations`, upsampled and added to the 1/4 features before `dilations`
    deep_width: int = 0
    deep_dilations: tuple[int, ...] = (1, 2)
    batch_norm: bool = False  # after every hidden convolution (deeper networks train steadily with it)
    # class logits averaged over this many of the heightmap's 8 symmetries (quarter turns, then mirrored): the heightmap
    # is orthographic, so a turned or mirrored scene is the same scene; each one more costs one more forward pass
    symmetries: int = 1
    # target_mask drops same-class fragments smaller than this (100 cells = 4 cm^2; a cube's top is ~400). Measured on
    # held-out scenes (results/identifier/metrics.json, sweep): 20 -> 86 % of cube-mask components are cubes, 100 -> 95 %,
    # with every visible cube still found
    min_blob_cells: int = 100

    def __post_init__(self) -> None:
        if self.inputs not in IDENTIFIER_INPUTS:
            raise ValueError(f"identifier inputs must be one of {IDENTIFIER_INPUTS}, got {self.inputs!r}")
        if not 1 <= self.symmetries <= 8:
            raise ValueError(f"identifier symmetries must be 1 to 8, got {self.symmetries}")

    def to_dict(self) -> dict:
        data = asdict(self)
        data["dilations"] = list(self.dilations)
        data["deep_dilations"] = list(self.deep_dilations)
        return data

    @classmethod
    def from_dict(cls, data: dict) -> IdentifierConfig:
        values = dict(data)
        for name in ("dilations", "deep_dilations"):
            if name in values:
                values[name] = tuple(int(d) for d in values[name])
        return config_from_dict(cls, values, "identifier")


class ShapeSegmenter(nn.Module):
    """Per-cell class logits (N, len(CLASSES), H, W) from (N, 4, H, W) inputs (see the module docstring)."""

    def __init__(self, config: IdentifierConfig = IdentifierConfig()) -> None:
        super().__init__()
        self.config = config
        stem, trunk = config.stem_width, config.trunk_width
        self.depth_only = config.inputs == "depth"
        norm = config.batch_norm

        def block(channels_in: int, channels_out: int, stride: int = 1, dilation: int = 1) -> nn.Module:
            conv = nn.Conv2d(channels_in, channels_out, 3, stride=stride, padding=dilation, dilation=dilation, bias=not norm)
            return nn.Sequential(conv, nn.BatchNorm2d(channels_out)) if norm else conv

        self.stem = block(1 if self.depth_only else 4, stem, stride=2)
        self.stem_more = nn.ModuleList(block(stem, stem) for _ in range(config.stem_convs - 1))
        self.down = block(stem, trunk, stride=2)
        self.deep = self.deep_context = self.deep_up = None
        if config.deep_width:
            self.deep = block(trunk, config.deep_width, stride=2)
            self.deep_context = nn.ModuleList(block(config.deep_width, config.deep_width, dilation=d)
                                              for d in config.deep_dilations)
            self.deep_up = nn.Conv2d(config.deep_width, trunk, 1)
        self.context = nn.ModuleList(block(trunk, trunk, dilation=d) for d in config.dilations)
        self.head = nn.Conv2d(trunk, len(CLASSES), 1)
        self.skip = nn.Conv2d(stem, len(CLASSES), 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        size = x.shape[-2:]
        if self.depth_only:
            x = x[:, DEPTH_CHANNEL:DEPTH_CHANNEL + 1]
        half = F.relu(self.stem(x))
        for conv in self.stem_more:
            half = half + F.relu(conv(half))
        features = F.relu(self.down(half))
        if self.deep is not None:
            deep = F.relu(self.deep(features))
            for conv in self.deep_context:
                deep = deep + F.relu(conv(deep))
            features = features + F.interpolate(self.deep_up(deep), size=features.shape[-2:], mode="bilinear",
                                                align_corners=False)
        for conv in self.context:
            features = features + F.relu(conv(features))
        logits = F.interpolate(self.head(features), size=half.shape[-2:], mode="bilinear", align_corners=False)
        logits = logits + self.skip(half)
        return F.interpolate(logits, size=size, mode="bilinear", align_corners=False)


def identifier_input(color: np.ndarray, depth: np.ndarray) -> torch.Tensor:
    """(4, H, W) float32: colour and depth normalised exactly as the policy's input (state.to_input)."""
    color, depth = np.asarray(color), np.asarray(depth)
    if color.ndim != 3 or color.shape[2] != 3 or color.dtype != np.uint8:
        raise ValueError(f"colour heightmap must be (H, W, 3) uint8, got {color.shape} {color.dtype}")
    if depth.shape != color.shape[:2]:
        raise ValueError(f"depth heightmap {depth.shape} does not match colour {color.shape[:2]}")
    rgb = torch.from_numpy(np.ascontiguousarray(color)).permute(2, 0, 1).float()
    rgb = (rgb / 255.0 - COLOR_MEAN) / COLOR_STD
    height = np.nan_to_num(depth.astype(np.float32, copy=False), nan=0.0, posinf=0.0, neginf=0.0)
    height = torch.from_numpy(np.clip(height, 0.0, DEPTH_CLIP_M) / DEPTH_SCALE_M).float()[None]
    return torch.cat([rgb, height], 0)


def blob_labels(class_map: np.ndarray, object_ids: np.ndarray, min_cells: int = 1) -> dict[int, int]:
    """object id -> majority class over its cells (ids < 0 are no object; objects with fewer than
    `min_cells` visible cells are left out). Background votes count: an object the network does not see
    gets BACKGROUND."""
    labels = {}
    for object_id in np.unique(object_ids):
        if object_id < 0:
            continue
        votes = np.bincount(class_map[object_ids == object_id].ravel(), minlength=len(CLASSES))
        if votes.sum() >= min_cells:
            labels[int(object_id)] = int(np.argmax(votes))
    return labels


def keep_blobs(mask: np.ndarray, min_cells: int) -> np.ndarray:
    """`mask` without its 8-connected components smaller than `min_cells`."""
    mask = np.asarray(mask, dtype=bool)
    if min_cells <= 1 or not mask.any():
        return mask
    count, components, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    big = np.zeros(count, dtype=bool)
    big[1:] = stats[1:, cv2.CC_STAT_AREA] >= min_cells
    return big[components]


class ShapeIdentifier:
    """A trained segmenter with the calls its users need: class maps and target masks."""

    def __init__(self, model: ShapeSegmenter, metadata: dict | None = None, device: str = "cpu", threads: int = 0) -> None:
        """`threads` > 0: torch intra-op threads set before every forward pass (torch's setting is global; the
        policy agent sets its own before each of its passes likewise); 0 leaves the caller's setting."""
        self.model = model.to(device).eval()
        self.device = torch.device(device)
        self.threads = int(threads)
        self.config = model.config
        self.metadata = dict(metadata or {})
        self.classes = CLASSES

    @torch.inference_mode()
    def logits(self, color: np.ndarray, depth: np.ndarray) -> torch.Tensor:
        """(len(CLASSES), H, W) float32 class logits of one heightmap pair."""
        x = identifier_input(color, depth)[None].to(self.device)
        if self.threads > 0 and torch.get_num_threads() != self.threads:
            torch.set_num_threads(self.threads)
        count = self.config.symmetries
        if count == 1:
            return self.model(x)[0].float()
        views = [torch.rot90(torch.flip(x, (3,)) if k >= 4 else x, k % 4, (2, 3)) for k in range(count)]
        logits = self.model(torch.cat(views)).float()
        back = [torch.rot90(logits[k:k + 1], -(k % 4), (2, 3)) for k in range(count)]
        back = [torch.flip(view, (3,)) if k >= 4 else view for k, view in enumerate(back)]
        return torch.cat(back).mean(0)

    def predict(self, color: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """(H, W) int64 class map, indices into CLASSES."""
        # numpy's arg-max over the channel axis: torch's argmax(dim=0) on (C, H, W) is strided and ~10x slower
        return self.logits(color, depth).cpu().numpy().argmax(0)

    def target_mask(self, color: np.ndarray, depth: np.ndarray, shape: str) -> np.ndarray:
        """(H, W) bool: the cells of the objects identified as `shape` (whole blobs, see keep_blobs)."""
        class_index(shape)  # an unknown shape fails before the forward pass
        return self.mask_of(self.predict(color, depth), shape)

    def mask_of(self, class_map: np.ndarray, shape: str) -> np.ndarray:
        """target_mask from a class map that predict() already made (no second forward pass)."""
        return keep_blobs(class_map == class_index(shape), self.config.min_blob_cells)


# -- files ------------------------------------------------------------------------------------------


def save_identifier(path: str | os.PathLike, model: ShapeSegmenter | ShapeIdentifier, metadata: dict | None = None) -> Path:
    """Write the identifier file atomically (temporary sibling + rename); returns its path."""
    if isinstance(model, ShapeIdentifier):
        metadata = {**model.metadata, **(metadata or {})}
        model = model.model
    payload = {
        "format": IDENTIFIER_FORMAT,
        "classes": list(CLASSES),
        "config": model.config.to_dict(),
        "weights": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "metadata": json.dumps(metadata or {}, default=str),
        "torch_version": str(torch.__version__),
    }
    path = Path(path)
    atomic_write(path, lambda handle: torch.save(payload, handle))
    return path


def load_identifier(path: str | os.PathLike, device: str = "cpu", threads: int = 0) -> ShapeIdentifier:
    """The identifier stored at `path`; IdentifierError with the reason when the file is unusable."""
    path = Path(path).expanduser()
    payload = load_payload(path, IDENTIFIER_FORMAT, ("classes", "config", "weights", "metadata"), IdentifierError,
                           not_a="shape identifier", kind="identifier file")
    if tuple(payload["classes"]) != CLASSES:
        raise IdentifierError(f"{path}: trained for classes {list(payload['classes'])}, this code uses {list(CLASSES)}")
    try:
        config = IdentifierConfig.from_dict(payload["config"])
        model = ShapeSegmenter(config)
        model.load_state_dict(payload["weights"])
        metadata = json.loads(payload["metadata"])
    except (TypeError, ValueError, KeyError, RuntimeError) as exc:
        raise IdentifierError(f"{path}: architecture or weights unusable ({str(exc).splitlines()[0]})") from None
    return ShapeIdentifier(model, metadata, device, threads)


# -- the policy's observations in targeted mode ------------------------------------------------------


def effective_target(parameter_target: str, outcome_target: str) -> str:
    """The target the policy conditions on: the sim's (its latest outcome's target_shape) when it has one,
    else the policy's own `target_shape` parameter. The reward follows the same rule, so the mask in a
    stored experience always marks the shape its reward was judged by."""
    return outcome_target or parameter_target


class TargetConditioner:
    """Builds the policy's observations: colour, depth and, with a 5-channel network, the target mask.

    `use_mask`: the network has the mask channel (fixed at start: it is the architecture). `identifier`:
    the loaded ShapeIdentifier or None. Whenever a mask cannot be made (no target, no identifier, the
    identifier failed or returned a wrong-shaped mask) the channel is all zeros, which the network reads as
    "no target known", and `condition` also returns why, for the node to log (throttled).
    """

    def __init__(self, use_mask: bool, identifier: ShapeIdentifier | None = None) -> None:
        self.use_mask = bool(use_mask)
        self.identifier = identifier

    def active(self, target: str) -> bool:
        """Observations carry a real target mask for `target`."""
        return self.use_mask and self.identifier is not None and bool(target)

    def describe(self, target: str, identifier_path: str = "") -> tuple[str, str]:
        """(level, message) for the log whenever the target or the identifier changes."""
        if not target:
            return "info", "untargeted: " + ("the mask channel is all zeros" if self.use_mask else "4-channel network")
        if not self.use_mask:
            return "warn", (f"target_shape {target!r} without an identifier: the targeted reward (+1/-1/0) applies, "
                            "but observations carry no target mask (4-channel network; start with "
                            "identifier:=FILE to condition the policy on the target)")
        if self.identifier is None:
            return "warn", (f"target_shape {target!r} but no identifier loaded: the targeted reward applies, the "
                            "target mask channel stays all zeros until identifier is set")
        return "info", f"targeted: observations carry the target mask of {target!r} from identifier {identifier_path}"

    def condition(self, obs: Observation, target: str) -> tuple[Observation, str | None]:
        """`obs` with its target mask (all zeros when none can be made) when the network takes one, else `obs`
        as it is; and a problem string (None when all went well) for the caller to log."""
        if not self.use_mask:
            return obs, None
        mask, problem = np.zeros(obs.shape, dtype=bool), None
        if self.active(target):
            try:
                made = np.asarray(self.identifier.target_mask(obs.color, obs.depth, target))
                if made.shape != mask.shape:
                    problem = f"identifier returned a {made.shape} mask for a {mask.shape} heightmap; mask left empty"
                else:
                    mask = made.astype(bool, copy=False)
            except Exception as exc:  # a failing identifier must not stop the policy: act without the mask
                problem = f"identifier failed ({type(exc).__name__}: {exc}); mask left empty"
        return Observation(obs.color, obs.depth, mask, obs.stamp_ns), problem

    def relabel(self, obs: Observation, shape: str) -> Observation | None:
        """`obs` conditioned on `shape` as if it were the target (hindsight relabelling, see loop.py): its
        mask channel remade for `shape`; None when no such mask can be made (no mask channel, no identifier,
        an identifier failure)."""
        if not self.active(shape):
            return None
        relabelled, problem = self.condition(obs, shape)
        return None if problem else relabelled
