"""The shape identifier's training: cross-entropy per cell on random crops of the labelled heightmaps, the table
down-weighted, random quarter-turns and flips, objects recoloured so that geometry must carry the label."""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from policy_node.shape_identifier import BACKGROUND, CLASSES, ShapeSegmenter, identifier_input

from .shape_identifier_data import LabelledSet, recolour_objects
from .shape_identifier_protocol import IdentifierProtocol


def _crop_origin(labels: np.ndarray, crop: int, rng: np.random.Generator) -> tuple[int, int]:
    """Top-left corner of a crop that holds object cells when the sample has any."""
    height, width = labels.shape
    rows, cols = np.nonzero(labels != BACKGROUND)
    if rows.size:
        k = int(rng.integers(rows.size))
        r0 = int(rows[k]) - int(rng.integers(crop))
        c0 = int(cols[k]) - int(rng.integers(crop))
    else:
        r0, c0 = int(rng.integers(height)), int(rng.integers(width))
    return int(np.clip(r0, 0, height - crop)), int(np.clip(c0, 0, width - crop))


def training_batch(data: LabelledSet, protocol: IdentifierProtocol, rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """(N, 4, crop, crop) inputs and (N, crop, crop) int64 labels, augmented."""
    crop = min(protocol.crop_cells, data.labels.shape[1], data.labels.shape[2])
    inputs, targets = [], []
    recolour = protocol.architecture.inputs != "depth"  # a depth-only network never sees the colours
    for index in rng.integers(len(data), size=protocol.batch_size):
        color = data.color[index]
        if recolour:
            color = recolour_objects(color, data.object_ids[index], rng, protocol.recolour_probability)
        r0, c0 = _crop_origin(data.labels[index], crop, rng)
        window = (slice(r0, r0 + crop), slice(c0, c0 + crop))
        x = identifier_input(color[window], data.depth[index][window])
        y = torch.from_numpy(data.labels[index][window].astype(np.int64))
        turns = int(rng.integers(4))  # the top-down heightmap has no preferred orientation
        x, y = torch.rot90(x, turns, (1, 2)), torch.rot90(y, turns, (0, 1))
        if rng.random() < 0.5:
            x, y = torch.flip(x, (2,)), torch.flip(y, (1,))
        inputs.append(x)
        targets.append(y)
    return torch.stack(inputs), torch.stack(targets)


CLASS_WEIGHTINGS = ("none", "balanced")


def class_weights(data: LabelledSet, protocol: IdentifierProtocol) -> torch.Tensor:
    """Cross-entropy weight per class: `background_weight` for the table, and per object class 1 or, with
    class_weighting="balanced", the inverse of its share of the object cells (normalised to mean 1 over the
    classes present; absent classes 1)."""
    if protocol.class_weighting not in CLASS_WEIGHTINGS:
        raise ValueError(f"class_weighting must be one of {CLASS_WEIGHTINGS}, got {protocol.class_weighting!r}")
    weights = torch.ones(len(CLASSES))
    if protocol.class_weighting == "balanced":
        counts = np.bincount(data.labels.ravel(), minlength=len(CLASSES)).astype(np.float64)
        present = [c for c in range(len(CLASSES)) if c != BACKGROUND and counts[c] > 0]
        inverse = np.array([1.0 / counts[c] for c in present])
        weights[present] = torch.tensor(inverse / inverse.mean(), dtype=torch.float32)
    weights[BACKGROUND] = protocol.background_weight
    return weights


def train_identifier(data: LabelledSet, protocol: IdentifierProtocol, progress: bool = True,
                     start: ShapeSegmenter | None = None) -> tuple[ShapeSegmenter, list[float]]:
    """Train a ShapeSegmenter on `data` (from scratch, or on from `start`'s weights with a fresh learning-rate
    schedule); returns it and the loss of every step."""
    use_threads(protocol.torch_threads)
    torch.manual_seed(protocol.seed)
    rng = np.random.default_rng(protocol.seed)
    model = ShapeSegmenter(protocol.architecture)
    if start is not None:
        model.load_state_dict(start.state_dict())
    optimizer = torch.optim.AdamW(model.parameters(), lr=protocol.lr, weight_decay=protocol.weight_decay)
    final = protocol.lr_final_fraction
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda step: final + (1 - final) * 0.5 * (1 + math.cos(math.pi * min(step, protocol.steps) / protocol.steps)))
    weights = class_weights(data, protocol)
    losses = []
    model.train()
    with tqdm(range(protocol.steps), desc="train identifier", unit="step", disable=not progress, dynamic_ncols=True,
              mininterval=1.0) as bar:
        for step in bar:
            x, y = training_batch(data, protocol, rng)
            loss = F.cross_entropy(model(x), y, weight=weights)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            schedule.step()
            losses.append(float(loss.detach()))
            if step % 20 == 0:
                bar.set_postfix(loss=f"{np.mean(losses[-20:]):.3f}")
    model.eval()
    return model, losses


def use_threads(count: int) -> None:
    if count > 0 and torch.get_num_threads() != count:
        torch.set_num_threads(count)
