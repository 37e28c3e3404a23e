"""The shape identifier's data: labelled heightmap samples from a seeded sim cell (each scene as dropped, then
after random grasps and pushes at object cells), their per-cell ground truth (`ground_truth.labelled_heightmaps`),
sets cached as npz files, the validation split, and objects recoloured to a random hue."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from cell_contract.files import atomic_write
from cell_contract.grid import HeightmapGrid
from grasp_sim_node.cell import CellConfig, GraspCell
from heightmap_node.projection import Projector
from policy_node.shape_identifier import BACKGROUND, class_index

from .ground_truth import NO_OBJECT, labelled_heightmaps
from .shape_identifier_protocol import IdentifierProtocol


@dataclass
class LabelledSet:
    """Heightmap samples with their per-cell ground truth."""

    color: np.ndarray  # (N, H, W, 3) uint8
    depth: np.ndarray  # (N, H, W) float32, NaN = empty
    labels: np.ndarray  # (N, H, W) uint8 class index (CLASSES)
    object_ids: np.ndarray  # (N, H, W) int32, NO_OBJECT = none

    def __len__(self) -> int:
        return len(self.color)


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
