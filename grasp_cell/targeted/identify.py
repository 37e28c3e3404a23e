"""`grasp_cell identify`: train the shape identifier from the sim's own ground truth and score it.

1. Data. Two sim cells with different seeds (train, held-out), each showing scenes of `num_objects`
   objects of `object_set` (default: 8 mixed, half training shapes, half held-out random_urdfs meshes).
   From every scene `snapshots_per_scene` heightmap pairs: the scene as dropped, then after each of a few
   random grasps / pushes at object cells (fewer objects, toppled and shoved ones, as the policy sees them).
   Labels: `ground_truth.labelled_heightmaps` (which object each heightmap cell shows, and its shape: the
   same ground truth the sim publishes as /grasp_cell/scene markers, cell-exact).
   With `--cache DIR` the sets are kept as npz files and reused (a set of N scenes is the first N of a longer
   one with the same seed). `--validation-scenes V` keeps the first V training-seed scenes out of training and
   scores them as "validation", for choosing settings without touching the held-out seed.
2. Training: cross-entropy per cell on random crops, background down-weighted (object classes weighted 1, or
   inversely to their cell counts with `--class-weighting balanced`), random quarter-turns and flips, and,
   with probability `recolour_probability` per object, its hue replaced by a random one (not for a
   depth-only network, which never reads colour).
3. Scoring on the held-out scenes, twice: as rendered ("plain") and with every object recoloured to a random
   hue ("recoloured"). Each training shape has one fixed colour in this sim, so on plain scenes colour alone
   gives the training shapes away (the colour-only baseline below shows how far); the recoloured score is
   what the network knows about geometry. Figures: per-cell accuracy over object cells, per-object (blob)
   accuracy by majority vote, a blob confusion matrix, per-shape recall, the majority-class chance level,
   the colour-only baselines (the sim's colour table, and a nearest-mean-colour classifier fitted on the
   training scenes), the target-mask IoU per shape and the identifier's time per 224 x 224 frame.

With `--random-colours` the sim itself gives every object a random colour (training and held-out scenes), so
colour says nothing about shape; `--inputs depth` makes the network read the depth heightmap alone.

Weights go to `--weights` (default runs/identifier/shape_identifier.pt, git-ignored); metrics to
`--metrics` (default results/identifier/metrics.json). Both files are written atomically.
"""

from __future__ import annotations

import json
import math
import shlex
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from cell_contract.files import atomic_write, atomic_write_json
from cell_contract.grid import HeightmapGrid
from cell_contract.shapes import OBJECT_SETS, SHAPE_COLOURS, SHAPES, TRAINING_SHAPES
from grasp_sim_node.cell import CellConfig, GraspCell
from heightmap_node.projection import Projector
from policy_node.shape_identifier import (BACKGROUND, CLASSES, IDENTIFIER_INPUTS, IdentifierConfig, ShapeIdentifier, ShapeSegmenter,
                                          blob_labels, class_index, identifier_input, keep_blobs, load_identifier,
                                          save_identifier)

from .ground_truth import NO_OBJECT, labelled_heightmaps


@dataclass
class IdentifierProtocol:
    """Every knob of data, training and scoring, named (stored in the weights file and metrics.json)."""

    # data
    object_set: str = "mixed"
    num_objects: int = 8
    train_scenes: int = 240
    heldout_scenes: int = 60
    snapshots_per_scene: int = 3  # the scene as dropped + after (snapshots - 1) random primitives
    train_seed: int = 1001  # sim seed of the training scenes
    heldout_seed: int = 2002  # sim seed of the held-out scenes (never seen in training)
    random_colours: bool = False  # the sim gives every object a random colour (grasp_sim_node random_colours)
    # training
    steps: int = 2000
    batch_size: int = 8
    crop_cells: int = 128  # square training crops (the net is fully convolutional; 224 at test time)
    lr: float = 3e-3
    lr_final_fraction: float = 0.05  # cosine decay to lr * this
    weight_decay: float = 1e-4
    background_weight: float = 0.2  # object cells are ~6 % of a heightmap
    # per-cell loss weight of each object class: "none" (1), or "balanced" (inverse to its share of the training
    # object cells, mean 1), so small shapes (cubes, cylinders) weigh as much as large ones (bars, arches)
    class_weighting: str = "none"
    validation_scenes: int = 0  # the first scenes of the training seed, kept out of training, scored to choose settings
    continued_from: str = ""  # the identifier file whose weights training started from ("" = from scratch)
    recolour_probability: float = 0.5  # per object and sample: hue replaced, so geometry must carry the label
    # torch threads (0 = torch's default). One: on this 2-core machine, shared with other runs, a training step
    # took 94 ms on 1 thread and 1056 ms on 2 (OpenMP barriers stall when a core is busy elsewhere)
    torch_threads: int = 1
    seed: int = 0  # network init, crops and augmentation
    # scoring
    min_blob_cells: int = 20  # scoring only: objects with fewer visible cells are not scored per blob (nor shapes for IoU)
    colour_baseline_tolerance: float = 0.06  # chromaticity distance to a training shape's colour
    architecture: IdentifierConfig = field(default_factory=IdentifierConfig)

    def to_dict(self) -> dict:
        data = asdict(self)
        data["architecture"] = self.architecture.to_dict()
        return data

    @classmethod
    def from_dict(cls, data: dict) -> IdentifierProtocol:
        values = dict(data)
        values["architecture"] = IdentifierConfig.from_dict(values.get("architecture", {}))
        return cls(**values)


@dataclass
class LabelledSet:
    """Heightmap samples with their per-cell ground truth."""

    color: np.ndarray  # (N, H, W, 3) uint8
    depth: np.ndarray  # (N, H, W) float32, NaN = empty
    labels: np.ndarray  # (N, H, W) uint8 class index (CLASSES)
    object_ids: np.ndarray  # (N, H, W) int32, NO_OBJECT = none

    def __len__(self) -> int:
        return len(self.color)


# -- data -------------------------------------------------------------------------------------------


def class_labels(object_ids: np.ndarray, shapes: dict[int, str]) -> np.ndarray:
    """(H, W) uint8 class index per cell from object ids and their shapes."""
    labels = np.full(object_ids.shape, BACKGROUND, dtype=np.uint8)
    for object_id, shape in shapes.items():
        labels[object_ids == object_id] = class_index(shape)
    return labels


def _random_primitive(cell: GraspCell, object_ids: np.ndarray, depth: np.ndarray, grid: HeightmapGrid,
                      rng: np.random.Generator) -> None:
    """A grasp or push at a random object cell: the scene changes as it does under the policy."""
    rows, cols = np.nonzero(object_ids != NO_OBJECT)
    if rows.size == 0:
        cell.reset_scene()
        return
    k = int(rng.integers(rows.size))
    x, y = grid.cell_center(rows[k], cols[k])
    z = float(np.nan_to_num(depth[rows[k], cols[k]])) + grid.workspace.z_min
    yaw = float(rng.uniform(-math.pi, math.pi))
    if rng.random() < 0.5:
        cell.grasp(float(x), float(y), z, yaw)
    else:
        cell.push(float(x) - 0.05 * math.cos(yaw), float(y) - 0.05 * math.sin(yaw), 0.02, yaw)  # through it


CACHE_EVERY_SCENES = 40  # a cached set being generated is written this often (usable before it is finished)


def set_cache_key(seed: int, protocol: IdentifierProtocol) -> str:
    """What determines a generated set apart from its length: a set of N scenes is the first N scenes of any
    longer set with the same key (the sim and the primitives' generator are seeded, scenes come in order)."""
    return (f"{protocol.object_set}-n{protocol.num_objects}-seed{seed}-snap{protocol.snapshots_per_scene}"
            f"-{'rc' if protocol.random_colours else 'plain'}")


def save_set(path: Path, data: LabelledSet, scenes: int) -> None:
    def write(handle) -> None:
        np.savez_compressed(handle, color=data.color, depth=data.depth, labels=data.labels, object_ids=data.object_ids,
                            scenes=np.int64(scenes))
    atomic_write(path, write)


def cached_set(cache: Path, scenes: int, seed: int, protocol: IdentifierProtocol) -> LabelledSet | None:
    """The first `scenes` scenes of the longest cached set with this key holding at least that many, or None."""
    key = set_cache_key(seed, protocol)
    longest = None
    for path in cache.glob(f"{key}-*scenes.npz"):
        held = int(path.name[len(key) + 1:-len("scenes.npz")])
        if held >= scenes and (longest is None or held > longest[0]):
            longest = (held, path)
    if longest is None:
        return None
    with np.load(longest[1]) as stored:
        n = scenes * protocol.snapshots_per_scene
        return LabelledSet(stored["color"][:n], stored["depth"][:n], stored["labels"][:n], stored["object_ids"][:n])


def generate_set(scenes: int, seed: int, protocol: IdentifierProtocol, progress: bool = True,
                 desc: str = "scenes", cache: Path | None = None) -> LabelledSet:
    """`scenes` x `snapshots_per_scene` labelled heightmap samples from a sim cell seeded with `seed`.

    With `cache` (a directory): taken from a cached set when one holds enough scenes, else generated and
    written there (every CACHE_EVERY_SCENES scenes, the partial set replacing the previous one)."""
    if cache is not None:
        found = cached_set(cache, scenes, seed, protocol)
        if found is not None:
            return found
        cache.mkdir(parents=True, exist_ok=True)
    grid = HeightmapGrid()
    projector = Projector(grid)
    rng = np.random.default_rng(seed)
    cell = GraspCell(CellConfig(seed=seed, object_set=protocol.object_set, num_objects=protocol.num_objects,
                                random_colours=protocol.random_colours))
    samples = []
    try:
        for scene in tqdm(range(scenes), desc=desc, unit="scene", disable=not progress, dynamic_ncols=True, mininterval=1.0):
            if scene:
                cell.reset_scene()
            for snapshot in range(protocol.snapshots_per_scene):
                hm = labelled_heightmaps(cell, projector, grid)
                samples.append((hm.color, hm.depth, class_labels(hm.object_ids, hm.shapes), hm.object_ids))
                if snapshot + 1 < protocol.snapshots_per_scene:
                    _random_primitive(cell, hm.object_ids, hm.depth, grid, rng)
            if cache is not None and (scene + 1 == scenes or (scene + 1) % CACHE_EVERY_SCENES == 0):
                _cache_partial(cache, set_cache_key(seed, protocol), _stack(samples), scene + 1)
    finally:
        cell.close()
    return _stack(samples)


def _stack(samples: list) -> LabelledSet:
    color, depth, labels, ids = (np.stack(part) for part in zip(*samples))
    return LabelledSet(color, depth.astype(np.float32), labels, ids.astype(np.int32))


def _cache_partial(cache: Path, key: str, data: LabelledSet, scenes: int) -> None:
    path = cache / f"{key}-{scenes}scenes.npz"
    save_set(path, data, scenes)
    for older in cache.glob(f"{key}-*scenes.npz"):
        held = int(older.name[len(key) + 1:-len("scenes.npz")])
        if held < scenes:  # a prefix of the set just written
            older.unlink(missing_ok=True)


def recolour_objects(color: np.ndarray, object_ids: np.ndarray, rng: np.random.Generator,
                     probability: float = 1.0) -> np.ndarray:
    """A copy of `color` in which each object, with `probability`, gets a random hue (saturation and value
    scaled randomly too; the shading within the object is kept)."""
    present = [i for i in np.unique(object_ids) if i != NO_OBJECT]
    chosen = [i for i in present if rng.random() < probability]
    if not chosen:
        return color.copy()
    hsv = cv2.cvtColor(color, cv2.COLOR_RGB2HSV).astype(np.float32)
    for object_id in chosen:
        cells = object_ids == object_id
        hsv[cells, 0] = rng.uniform(0, 180)  # OpenCV hue is 0..179
        hsv[cells, 1] = np.clip(np.maximum(hsv[cells, 1], 60) * rng.uniform(0.6, 1.3), 0, 255)
        hsv[cells, 2] = np.clip(hsv[cells, 2] * rng.uniform(0.75, 1.2), 0, 255)
    return cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2RGB)


# -- training ---------------------------------------------------------------------------------------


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


def split_validation(data: LabelledSet, protocol: IdentifierProtocol) -> tuple[LabelledSet, LabelledSet | None]:
    """(training part, validation part): the first `validation_scenes` scenes (all their snapshots) held out, so the
    validation scenes stay the same whatever the number of training scenes."""
    if protocol.validation_scenes <= 0:
        return data, None
    if protocol.validation_scenes >= protocol.train_scenes:
        raise ValueError("validation_scenes must be fewer than train_scenes")
    cut = protocol.validation_scenes * protocol.snapshots_per_scene
    parts = (data.color, data.depth, data.labels, data.object_ids)
    return LabelledSet(*(a[cut:] for a in parts)), LabelledSet(*(a[:cut] for a in parts))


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


# -- scoring ----------------------------------------------------------------------------------------


def _chromaticity(rgb: np.ndarray) -> np.ndarray:
    rgb = np.asarray(rgb, dtype=np.float64)
    return rgb[..., :2] / np.maximum(rgb.sum(-1, keepdims=True), 1e-6)


REFERENCE_CHROMATICITY = {shape: _chromaticity(np.array(SHAPE_COLOURS[shape][:3])) for shape in TRAINING_SHAPES}


def colour_only_label(mean_rgb: np.ndarray, tolerance: float) -> int:
    """The baseline that knows only the sim's colour table: the training shape of the nearest reference
    chromaticity when within `tolerance`, else 'novel'."""
    chroma = _chromaticity(mean_rgb)
    shape, distance = min(((s, float(np.linalg.norm(chroma - c))) for s, c in REFERENCE_CHROMATICITY.items()),
                          key=lambda item: item[1])
    return class_index(shape if distance <= tolerance else "novel")


class ColourOnlyClassifier:
    """What colour alone tells: each object's mean colour (chromaticity and brightness) against the
    per-class mean colours of the training objects, nearest wins. Fitted on the training scenes as they
    were rendered, so with the sim's fixed shape colours it reads the colour table, and with random colours
    it should do no better than guessing."""

    def __init__(self, data: LabelledSet, min_cells: int) -> None:
        features, classes = [], []
        for k in range(len(data)):
            ids = data.object_ids[k]
            for object_id in np.unique(ids):
                cells = ids == object_id
                if object_id == NO_OBJECT or cells.sum() < min_cells:
                    continue
                features.append(self.feature(data.color[k][cells].mean(0)))
                classes.append(int(data.labels[k][cells][0]))
        features, classes = np.array(features), np.array(classes)
        self.classes = np.unique(classes)
        self.centroids = np.stack([features[classes == c].mean(0) for c in self.classes])

    @staticmethod
    def feature(mean_rgb: np.ndarray) -> np.ndarray:
        return np.append(_chromaticity(mean_rgb), float(np.mean(mean_rgb)) / 255.0)

    def label(self, mean_rgb: np.ndarray) -> int:
        distances = np.linalg.norm(self.centroids - self.feature(mean_rgb), axis=1)
        return int(self.classes[int(np.argmin(distances))])


def evaluate(identifier: ShapeIdentifier, data: LabelledSet, protocol: IdentifierProtocol,
             recolour_seed: int | None = None, colour_classifier: ColourOnlyClassifier | None = None) -> dict:
    """Held-out scores of `identifier` on `data` (recoloured per object when `recolour_seed` is given)."""
    rng = np.random.default_rng(recolour_seed) if recolour_seed is not None else None
    n = len(CLASSES)
    cell_confusion = np.zeros((n, n), dtype=np.int64)  # object cells only: truth x prediction
    blob_confusion = np.zeros((n, n), dtype=np.int64)
    colour_baseline_hits = blobs = 0
    fitted_confusion = np.zeros((n, n), dtype=np.int64)
    mask_iou = {shape: [] for shape in SHAPES}
    mask_components = {shape: [0, 0] for shape in SHAPES}  # [components, those that are an object of the shape]
    for k in range(len(data)):
        color = data.color[k] if rng is None else recolour_objects(data.color[k], data.object_ids[k], rng, 1.0)
        predicted = identifier.predict(color, data.depth[k])
        truth = data.labels[k].astype(np.int64)
        ids = data.object_ids[k]
        on_objects = ids != NO_OBJECT
        np.add.at(cell_confusion, (truth[on_objects], predicted[on_objects]), 1)
        for object_id, label in blob_labels(predicted, ids, protocol.min_blob_cells).items():
            cells = ids == object_id
            true_class = int(truth[cells][0])
            blob_confusion[true_class, label] += 1
            blobs += 1
            colour_baseline_hits += colour_only_label(color[cells].mean(0), protocol.colour_baseline_tolerance) == true_class
            if colour_classifier is not None:
                fitted_confusion[true_class, colour_classifier.label(color[cells].mean(0))] += 1
        for shape in SHAPES:
            truth_mask = truth == class_index(shape)
            made = identifier.mask_of(predicted, shape)
            if truth_mask.sum() >= protocol.min_blob_cells:
                mask_iou[shape].append(float((made & truth_mask).sum() / max(1, (made | truth_mask).sum())))
            found, right = mask_component_hits(made, ids, truth, class_index(shape))
            mask_components[shape][0] += found
            mask_components[shape][1] += right
    blob_truth = blob_confusion.sum(1)
    majority = int(np.argmax(blob_truth))
    fitted = {}
    if colour_classifier is not None:
        fitted = {"blob_colour_only_fitted": _ratio(np.trace(fitted_confusion), blobs),
                  "blob_colour_only_fitted_recall": {CLASSES[c]: _ratio(fitted_confusion[c, c], blob_truth[c])
                                                     for c in range(1, n) if blob_truth[c]},
                  "blob_chance_uniform": _ratio(1, int((blob_truth > 0).sum()))}
    return fitted | {
        "samples": len(data),
        "object_cells": int(cell_confusion.sum()),
        "cell_accuracy_on_objects": _ratio(np.trace(cell_confusion), cell_confusion.sum()),
        "blobs": int(blobs),
        "blob_accuracy": _ratio(np.trace(blob_confusion), blobs),
        "blob_chance_majority_class": _ratio(blob_truth[majority], blobs),
        "blob_majority_class": CLASSES[majority],
        "blob_colour_only_baseline": _ratio(colour_baseline_hits, blobs),
        "blob_recall": {CLASSES[c]: _ratio(blob_confusion[c, c], blob_truth[c]) for c in range(1, n) if blob_truth[c]},
        "blob_confusion": {"rows_truth_columns_predicted": list(CLASSES),
                           "counts": blob_confusion[1:].tolist()},  # row 0 (background objects) is empty
        "target_mask_iou_mean": {s: round(float(np.mean(v)), 4) for s, v in mask_iou.items() if v},
        # what the policy acts on: of the connected components of target_mask(shape), the share that are
        # (mostly) an object of that shape; the rest are other objects or table the policy may grasp wrongly
        "target_mask_component_precision": {s: _ratio(right, found) for s, (found, right) in mask_components.items()},
        "target_mask_components": {s: found for s, (found, _) in mask_components.items()},
    }


def mask_component_hits(mask: np.ndarray, object_ids: np.ndarray, truth: np.ndarray, target: int) -> tuple[int, int]:
    """(components of `mask`, components whose cells mostly show one object of class `target`)."""
    if not mask.any():
        return 0, 0
    count, components = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    right = 0
    for component in range(1, count):
        cells = components == component
        ids, votes = np.unique(object_ids[cells], return_counts=True)
        owner = ids[np.argmax(votes)]
        right += bool(owner != NO_OBJECT and truth[object_ids == owner][0] == target)
    return count - 1, right


def _ratio(hits, total) -> float | None:
    return round(float(hits) / float(total), 4) if total else None


def time_per_frame_ms(identifier: ShapeIdentifier, data: LabelledSet, repeats: int = 20) -> dict:
    """Median wall time of predict() and target_mask() on one full heightmap (on the machine that runs it, under its present load)."""
    color, depth = data.color[0], data.depth[0]
    identifier.target_mask(color, depth, "cube")  # warm-up
    times = {"predict": [], "target_mask": []}
    for _ in range(repeats):
        start = time.perf_counter()
        identifier.predict(color, depth)
        times["predict"].append(time.perf_counter() - start)
        start = time.perf_counter()
        identifier.target_mask(color, depth, "cube")
        times["target_mask"].append(time.perf_counter() - start)
    return {k: round(1e3 * float(np.median(v)), 2) for k, v in times.items()} | {"threads": torch.get_num_threads(),
                                                                                  "size": list(depth.shape)}


def confusion_summary(scores: dict) -> str:
    """The blob confusion matrix as a small text table (rows: truth, columns: predicted)."""
    classes = scores["blob_confusion"]["rows_truth_columns_predicted"]
    short = [c[:6] for c in classes]
    lines = ["truth \\ pred  " + " ".join(f"{s:>6}" for s in short)]
    for name, row in zip(classes[1:], scores["blob_confusion"]["counts"]):
        lines.append(f"{name[:12]:<13} " + " ".join(f"{v:>6d}" for v in row))
    return "\n".join(lines)


def use_threads(count: int) -> None:
    if count > 0 and torch.get_num_threads() != count:
        torch.set_num_threads(count)


def run_protocol(protocol: IdentifierProtocol, weights: Path, progress: bool = True, cache: Path | None = None,
                 validation_only: bool = False, command: str = "") -> dict:
    """Generate, train, score and save; returns the metrics. With `validation_only` the held-out scenes are
    neither generated nor scored (settings are chosen on the validation scenes of the training seed)."""
    use_threads(protocol.torch_threads)
    start = time.monotonic()
    train = generate_set(protocol.train_scenes, protocol.train_seed, protocol, progress, "train scenes", cache)
    train, validation = split_validation(train, protocol)
    if validation_only and validation is None:
        raise SystemExit("grasp_cell identify: --validation-only needs --validation-scenes")
    heldout = None if validation_only else generate_set(protocol.heldout_scenes, protocol.heldout_seed, protocol,
                                                        progress, "held-out scenes", cache)
    generated = time.monotonic()
    start_from = load_identifier(protocol.continued_from) if protocol.continued_from else None
    model, losses = train_identifier(train, protocol, progress, start_from.model if start_from else None)
    trained = time.monotonic()
    identifier = ShapeIdentifier(model)
    colour_only = ColourOnlyClassifier(train, protocol.min_blob_cells)
    some_training = LabelledSet(*(a[:60] for a in (train.color, train.depth, train.labels, train.object_ids)))
    metrics = {"protocol": protocol.to_dict(), "classes": list(CLASSES)}
    if command:
        metrics["command"] = command
    if validation is not None:
        metrics["validation"] = evaluate(identifier, validation, protocol, colour_classifier=colour_only)
    if heldout is not None:
        metrics["heldout_plain"] = evaluate(identifier, heldout, protocol, colour_classifier=colour_only)
        metrics["heldout_recoloured"] = evaluate(identifier, heldout, protocol, recolour_seed=protocol.heldout_seed,
                                                 colour_classifier=colour_only)
    metrics |= {
        "train_plain": evaluate(identifier, some_training, protocol),
        "parameters": sum(p.numel() for p in model.parameters()),
        "final_loss_mean_last_100": round(float(np.mean(losses[-100:])), 4),
        "loss_mean_per_tenth": [round(float(np.mean(part)), 4) for part in np.array_split(np.array(losses), 10)],
    }
    if heldout is not None:
        metrics["target_mask_min_blob_cells_sweep"] = min_blob_sweep(identifier, heldout)
    metrics |= {
        "time_per_frame_ms": time_per_frame_ms(identifier, heldout or validation),
        "wall_s": {"data": round(generated - start, 1), "training": round(trained - generated, 1),
                   "scoring": round(time.monotonic() - trained, 1)},
        "weights_file": str(weights),
        "torch_version": str(torch.__version__),
    }
    metadata = {"protocol": protocol.to_dict(), "command": command}
    if start_from is not None:  # how the starting weights were made, so the chain of commands stays on record
        metadata["continued_from"] = {k: start_from.metadata.get(k) for k in ("command", "continued_from", "protocol")
                                      if start_from.metadata.get(k)}
    for name, key in (("validation", "validation_blob_accuracy"), ("heldout_plain", "heldout_blob_accuracy"),
                      ("heldout_recoloured", "heldout_recoloured_blob_accuracy")):
        if name in metrics:
            metadata[key] = metrics[name]["blob_accuracy"]
    save_identifier(weights, identifier, metadata)
    return metrics


MIN_BLOB_SWEEP = (20, 50, 100, 150, 200)  # target_mask fragment thresholds scored side by side


def min_blob_sweep(identifier: ShapeIdentifier, data: LabelledSet, values=MIN_BLOB_SWEEP) -> dict:
    """Per target shape and fragment threshold: component precision, the share of samples showing that
    shape (>= 20 cells) whose mask finds it, and the share of all samples whose mask holds a wrong component."""
    predictions = [identifier.predict(data.color[k], data.depth[k]) for k in range(len(data))]
    sweep = {}
    for shape in SHAPES:
        target = class_index(shape)
        sweep[shape] = {}
        for min_cells in values:
            found = right = shown = shown_found = with_wrong = 0
            for k, predicted in enumerate(predictions):
                mask = keep_blobs(predicted == target, min_cells)
                f, r = mask_component_hits(mask, data.object_ids[k], data.labels[k], target)
                found, right = found + f, right + r
                visible = int((data.labels[k] == target).sum()) >= 20
                shown, shown_found, with_wrong = shown + visible, shown_found + (visible and r > 0), with_wrong + (f > r)
            sweep[shape][str(min_cells)] = {"component_precision": _ratio(right, found),
                                            "target_found": _ratio(shown_found, shown),
                                            "samples_with_a_wrong_component": _ratio(with_wrong, len(predictions))}
    return sweep


def rescore(weights: Path, metrics_path: Path, progress: bool = True, min_blob_cells: int | None = None,
            weights_out: Path | None = None, cache: Path | None = None, symmetries: int | None = None,
            validation_only: bool = False) -> dict:
    """Score an existing identifier file again on its protocol's validation scenes (when it kept any) and held-out
    scenes (regenerated: the sim is seeded) and refresh those entries of the metrics file, keeping the training
    record. With `min_blob_cells` or `symmetries`, that post-processing is changed first and the file written to
    `weights_out` (same weights). With `validation_only`, the held-out scenes are left alone."""
    identifier = load_identifier(weights)
    protocol = IdentifierProtocol.from_dict(identifier.metadata["protocol"])
    changes = {k: int(v) for k, v in {"min_blob_cells": min_blob_cells, "symmetries": symmetries}.items() if v is not None}
    if changes:
        if weights_out is None:
            raise SystemExit("--min-blob-cells or --symmetries with --rescore needs --weights-out (the file it changes is "
                             "not overwritten)")
        identifier.model.config = replace(identifier.model.config, **changes)
        identifier.config = identifier.model.config
        protocol = replace(protocol, architecture=identifier.config)
        save_identifier(weights_out, identifier, {"protocol": protocol.to_dict(), "derived_from": str(weights)})
        identifier = load_identifier(weights_out)
    use_threads(protocol.torch_threads)
    start = time.monotonic()
    metrics = json.loads(metrics_path.read_text()) if metrics_path.is_file() else {"protocol": protocol.to_dict()}
    metrics["scored_file"] = str(weights_out or weights)
    metrics["scored_min_blob_cells"] = identifier.config.min_blob_cells
    metrics["scored_symmetries"] = identifier.config.symmetries
    validation = None
    if protocol.validation_scenes > 0:
        train = generate_set(protocol.train_scenes, protocol.train_seed, protocol, progress, "train scenes", cache)
        validation = split_validation(train, protocol)[1]
        metrics["validation"] = evaluate(identifier, validation, protocol)
    elif validation_only:
        raise SystemExit("grasp_cell identify: --validation-only: this file kept no validation scenes")
    heldout = None
    if not validation_only:
        heldout = generate_set(protocol.heldout_scenes, protocol.heldout_seed, protocol, progress, "held-out scenes", cache)
        metrics["heldout_plain"] = evaluate(identifier, heldout, protocol)
        metrics["heldout_recoloured"] = evaluate(identifier, heldout, protocol, recolour_seed=protocol.heldout_seed)
        metrics["target_mask_min_blob_cells_sweep"] = min_blob_sweep(identifier, heldout)
    metrics["time_per_frame_ms"] = time_per_frame_ms(identifier, heldout or validation)
    metrics["rescored_wall_s"] = round(time.monotonic() - start, 1)
    return metrics


def add_arguments(parser) -> None:
    parser.add_argument("--weights", default="runs/identifier/shape_identifier.pt",
                          help="identifier file to write (default runs/identifier/shape_identifier.pt)")
    parser.add_argument("--metrics", default="results/identifier/metrics.json",
                          help="held-out metrics JSON (default results/identifier/metrics.json)")
    parser.add_argument("--train-scenes", type=int, help="training scenes (default 240)")
    parser.add_argument("--heldout-scenes", type=int, help="held-out scenes, another sim seed (default 60)")
    parser.add_argument("--steps", type=int, help="optimizer steps (default 2000)")
    parser.add_argument("--object-set", choices=OBJECT_SETS, help="default mixed")
    parser.add_argument("--num-objects", type=int, help="objects per scene (default 8)")
    parser.add_argument("--recolour-probability", type=float,
                          help="per object and training sample: replace its hue (default 0.5)")
    parser.add_argument("--seed", type=int, help="network init and augmentation seed (default 0)")
    parser.add_argument("--random-colours", action="store_true",
                        help="the sim gives every object a random colour (training and held-out scenes)")
    parser.add_argument("--inputs", choices=IDENTIFIER_INPUTS,
                        help="what the network reads: colour_depth (default) or depth (geometry only)")
    parser.add_argument("--train-seed", type=int, help="sim seed of the training scenes (default 1001)")
    parser.add_argument("--heldout-seed", type=int, help="sim seed of the held-out scenes (default 2002)")
    parser.add_argument("--threads", type=int, help="torch threads (default: torch's)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.add_argument("--rescore", action="store_true", help="no training: score the existing --weights file again on "
                          "its protocol's held-out scenes and refresh those entries of --metrics")
    parser.add_argument("--min-blob-cells", type=int, help="target_mask drops same-class fragments smaller than this "
                          "(default 100); with --rescore: change an existing file's setting, written to --weights-out")
    parser.add_argument("--weights-out", help="with --rescore --min-blob-cells: where the changed file goes")
    parser.add_argument("--batch-size", type=int, help="training crops per step (default 8)")
    parser.add_argument("--crop-cells", type=int, help="side of the square training crops (default 128)")
    parser.add_argument("--lr", type=float, help="AdamW learning rate, cosine-decayed (default 3e-3)")
    parser.add_argument("--class-weighting", choices=CLASS_WEIGHTINGS,
                        help="object classes' loss weights: none (default) or balanced (inverse to their cell share)")
    parser.add_argument("--architecture", help="JSON object of IdentifierConfig fields, e.g. '{\"trunk_width\": 48, "
                        "\"deep_width\": 64, \"batch_norm\": true}' (default: the 33 k-parameter network)")
    parser.add_argument("--validation-scenes", type=int, help="the first N training-seed scenes are held out of training and "
                        "scored as 'validation' (for choosing settings; default 0)")
    parser.add_argument("--validation-only", action="store_true", help="with --validation-scenes: do not generate or score "
                        "the held-out scenes (choose settings first, score the chosen file with --rescore)")
    parser.add_argument("--symmetries", type=int, help="class logits averaged over this many of the heightmap's 8 "
                        "symmetries (default 1); with --rescore: change an existing file's setting, written to --weights-out")
    parser.add_argument("--continue-from", help="identifier file to continue training from (its architecture and weights; "
                        "a fresh learning-rate schedule of --steps)")
    parser.add_argument("--cache", help="directory of generated scene sets (npz, reused when the seed, set, colours and "
                        "snapshots match and enough scenes are held)")


def main(args) -> int:
    weights, metrics_path = Path(args.weights), Path(args.metrics)
    cache = Path(args.cache) if args.cache else None
    command = "grasp_cell identify " + shlex.join(sys.argv[2:]) if sys.argv[1:2] == ["identify"] else ""
    if args.rescore:
        metrics = rescore(weights, metrics_path, not args.quiet, args.min_blob_cells,
                          Path(args.weights_out) if args.weights_out else None, cache, args.symmetries,
                          args.validation_only)
        if command:
            metrics["rescore_command"] = command
        atomic_write_json(metrics_path, metrics)
        print_metrics(metrics, weights, metrics_path)
        return 0
    overrides = {k: v for k, v in {
        "train_scenes": args.train_scenes, "heldout_scenes": args.heldout_scenes, "steps": args.steps,
        "object_set": args.object_set, "num_objects": args.num_objects, "recolour_probability": args.recolour_probability,
        "seed": args.seed, "torch_threads": args.threads, "train_seed": args.train_seed, "heldout_seed": args.heldout_seed,
        "random_colours": True if args.random_colours else None, "batch_size": args.batch_size,
        "crop_cells": args.crop_cells, "lr": args.lr, "class_weighting": args.class_weighting,
        "validation_scenes": args.validation_scenes, "continued_from": args.continue_from,
    }.items() if v is not None}
    architecture = json.loads(args.architecture) if args.architecture else {}
    if args.continue_from:
        if architecture:
            raise SystemExit("grasp_cell identify: --continue-from takes the architecture of the file it continues")
        architecture = load_identifier(Path(args.continue_from)).config.to_dict()
    if not isinstance(architecture, dict):
        raise SystemExit("grasp_cell identify: --architecture takes a JSON object")
    architecture |= {k: v for k, v in {"min_blob_cells": args.min_blob_cells, "inputs": args.inputs,
                                       "symmetries": args.symmetries}.items() if v is not None}
    if architecture:
        try:
            overrides["architecture"] = IdentifierConfig.from_dict(architecture)
        except (TypeError, ValueError) as error:
            raise SystemExit(f"grasp_cell identify: --architecture: {error}") from None
    protocol = IdentifierProtocol(**overrides)
    if protocol.train_seed == protocol.heldout_seed:
        raise SystemExit("grasp_cell identify: --train-seed and --heldout-seed must differ (held-out scenes are unseen)")
    metrics = run_protocol(protocol, weights, progress=not args.quiet, cache=cache, validation_only=args.validation_only,
                           command=command)
    atomic_write_json(metrics_path, metrics)
    print_metrics(metrics, weights, metrics_path)
    return 0


def print_metrics(metrics: dict, weights: Path, metrics_path: Path) -> None:
    for name in ("validation", "heldout_plain", "heldout_recoloured"):
        if name not in metrics:
            continue
        s = metrics[name]
        print(f"{name}: cells on objects {s['cell_accuracy_on_objects']}, blobs {s['blob_accuracy']} of {s['blobs']} "
              f"(chance {s['blob_chance_majority_class']} = always {s['blob_majority_class']}; colour-only baseline "
              f"{s['blob_colour_only_baseline']}; fitted colour-only {s.get('blob_colour_only_fitted')}); recall "
              f"{s['blob_recall']}; target-mask IoU {s['target_mask_iou_mean']}, component precision "
              f"{s['target_mask_component_precision']}")
        print(f"{name} blob confusion:\n" + confusion_summary(s))
    print(f"time per 224x224 frame: {metrics['time_per_frame_ms']}; weights {weights}; metrics {metrics_path}")
