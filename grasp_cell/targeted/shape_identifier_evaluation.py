"""The shape identifier's scores on labelled scenes: per-cell and per-object (blob) accuracy, the blob confusion
matrix and recall per shape, the chance level, the colour-only baselines (the sim's colour table, and a
nearest-mean-colour classifier), the target mask's IoU and component precision, and the time per frame."""

from __future__ import annotations

import time

import cv2
import numpy as np
import torch

from cell_contract.shapes import SHAPE_COLOURS, SHAPES, TRAINING_SHAPES
from policy_node.shape_identifier import CLASSES, ShapeIdentifier, blob_labels, class_index, keep_blobs

from .ground_truth import NO_OBJECT
from .shape_identifier_data import LabelledSet, recolour_objects
from .shape_identifier_protocol import IdentifierProtocol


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
