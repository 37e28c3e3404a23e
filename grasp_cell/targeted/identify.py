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

The three steps are `shape_identifier_data`, `shape_identifier_training` and `shape_identifier_evaluation` beside
this command (their knobs in `shape_identifier_protocol`), flat modules named after the model they make
(policy_node/shape_identifier.py) rather than a subpackage, because this wing's other parts (ground_truth, metrics,
scoring) are flat modules too and the shared prefix already keeps the family together in a listing.
"""

from __future__ import annotations

import json
import shlex
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from cell_contract.files import atomic_write_json
from cell_contract.shapes import OBJECT_SETS
from policy_node.shape_identifier import (CLASSES, IDENTIFIER_INPUTS, IdentifierConfig, ShapeIdentifier, load_identifier,
                                          save_identifier)

from .shape_identifier_data import LabelledSet, cached_set, generate_set, recolour_objects, set_cache_key, split_validation
from .shape_identifier_evaluation import (ColourOnlyClassifier, colour_only_label, confusion_summary, evaluate,
                                          mask_component_hits, min_blob_sweep, time_per_frame_ms)
from .shape_identifier_protocol import IdentifierProtocol
from .shape_identifier_training import CLASS_WEIGHTINGS, class_weights, train_identifier, use_threads

# what other code imports from the command's module (tests among it); each name is defined in one of the parts
__all__ = [
    "IdentifierProtocol", "LabelledSet", "add_arguments", "cached_set", "class_weights", "colour_only_label", "evaluate",
    "generate_set", "main", "mask_component_hits", "recolour_objects", "rescore", "run_protocol", "set_cache_key",
    "split_validation", "train_identifier",
]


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
