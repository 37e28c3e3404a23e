"""The objects of the cell: object sets, the shapes they are made of, and mesh files.

Sets (`OBJECT_SETS`):
- `blocks` (the default): toy blocks in the spirit of Zeng et al. 2018 sized against the Panda's
  8 cm opening. Most of them fit between the fingers across one side only (bars, plates, arches,
  half-cylinders), so the rotation of a grasp matters; cubes, cylinders and prisms are the easy ones.
- `irregular`: the held-out geometry class. pybullet_data `random_urdfs` meshes whose number ends in
  5, scaled to three footprints (5, 7, 9 cm, so a third exceed the opening along their long axis),
  and concave L, T and U pieces (compound collision shapes) that a centre grasp does not meet.
  All share the label `novel`.
- `blocks_irregular`: each object a block or an irregular piece, p = 0.5.
- `train`, `novel`, `mixed`: the earlier 2-6 cm primitives, `random_urdfs` ending in 0 scaled to
  5 cm, and the two mixed; kept so that figures measured on them can be reproduced.

Every object's marker box (`SceneObject.scale`, `box_offset`) is its bounding box in its own frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p

from cell_contract.shapes import (  # noqa: F401  (re-exported)
    BLOCK_SHAPES, NOVEL_SHAPE, OBJECT_SETS, SHAPE_COLOURS, SHAPES, TRAINING_SHAPES)

# The targets a retargeting scene draws from: the set's named shapes (the held-out pieces share
# one label, which only the all-held-out sets offer as a target).
TARGET_SHAPES_OF_SET = {
    "blocks": BLOCK_SHAPES, "irregular": (NOVEL_SHAPE,), "blocks_irregular": BLOCK_SHAPES,
    "train": TRAINING_SHAPES, "novel": (NOVEL_SHAPE,), "mixed": TRAINING_SHAPES,
}
# Which geometry a named shape gets in each set: `blocks` sizes in the new sets, the earlier sizes in
# the old ones (a cube is 5 cm among blocks, 4 cm in `train`).
FAMILY_OF_SET = {"blocks": "blocks", "irregular": "blocks", "blocks_irregular": "blocks",
                 "train": "train", "novel": "train", "mixed": "train"}
DROP_SPREAD_OF_FAMILY = {"blocks": 0.15, "train": 0.08}  # metres, see CellConfig.drop_spread
NOVEL_MESH_IDS = tuple(range(0, 1000, 10))  # `novel`: random_urdfs/000, 010, ..., 990
IRREGULAR_MESH_IDS = tuple(range(5, 1000, 10))  # `irregular`: random_urdfs/005, 015, ..., 995
NOVEL_MAX_FOOTPRINT = 0.05  # metres, largest horizontal extent after scaling (`novel`)
NOVEL_MAX_HEIGHT = 0.05
# `irregular` meshes: footprint by mesh number, cycling; 9 cm is past the 8 cm opening.
IRREGULAR_FOOTPRINTS = (0.05, 0.07, 0.09)
IRREGULAR_MAX_HEIGHT = 0.06
IRREGULAR_PIECES = ("L", "T", "U")
IRREGULAR_PIECE_PROBABILITY = 0.4  # an irregular object is an L/T/U piece, else a mesh
BLOCK_SIZE_JITTER = 0.05  # blocks: every size x U(0.95, 1.05); the earlier set used 0.10
OBJECT_MASS = 0.08  # kg

PIECE_COLOURS = {"L": (0.55, 0.60, 0.65, 1.0), "T": (0.35, 0.45, 0.30, 1.0), "U": (0.50, 0.40, 0.55, 1.0)}


@dataclass
class SceneObject:
    body: int
    object_id: int  # stable id within the scene (marker id)
    shape: str
    name: str
    scale: tuple[float, float, float]  # bounding box size (x, y, z) in the object's frame (m), for markers
    colour: tuple[float, float, float, float]
    # centre of that box in the object's frame, relative to the body's base position (meshes from
    # files need not be centred on their origin)
    box_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Geometry:
    """PyBullet shape arguments of one object; `compound` ones go to the create*ShapeArray calls."""

    collision: dict
    visual: dict
    size: tuple[float, float, float]
    compound: bool = False


def _extrusion(polygon: list[tuple[float, float]], length: float, axis: str):
    """Vertices and outward triangles of a convex CCW polygon extruded along `axis` ('z' or 'x').

    For axis 'z' the polygon lies in (x, y); for 'x' in (y, z). Centred on the extrusion.
    """
    n = len(polygon)

    def place(u, v, w):
        return (u, v, w) if axis == "z" else (w, u, v)

    vertices = [place(u, v, -length / 2) for u, v in polygon] + [place(u, v, length / 2) for u, v in polygon]
    indices = []
    for i in range(1, n - 1):
        indices += [0, i + 1, i]  # bottom cap, facing -axis
        indices += [n, n + i, n + i + 1]  # top cap, facing +axis
    for i in range(n):
        j = (i + 1) % n
        indices += [i, j, n + j, i, n + j, n + i]
    return vertices, indices


def _triangle_section(side: float) -> list[tuple[float, float]]:
    """Equilateral triangle in (y, z), base down, centred at mid-height."""
    height = side * math.sqrt(3) / 2
    return [(-side / 2, -height / 2), (side / 2, -height / 2), (0.0, height / 2)]


def _half_disc(radius: float, segments: int = 12) -> list[tuple[float, float]]:
    """Semicircle in (y, z), flat side down, centred at mid-height."""
    return [(radius * math.cos(a), radius * math.sin(a) - radius / 2) for a in np.linspace(0.0, math.pi, segments)]


def _mesh(vertices, indices=None):
    """Collision meshes are convex hulls of their vertices; visual meshes need triangles."""
    geometry = dict(shapeType=p.GEOM_MESH, vertices=vertices)
    if indices is not None:
        geometry["indices"] = indices
    return geometry


def _box(size) -> Geometry:
    half = [v / 2 for v in size]
    geometry = dict(shapeType=p.GEOM_BOX, halfExtents=half)
    return Geometry(geometry, geometry, tuple(float(v) for v in size))


def _box_parts(parts, size) -> Geometry:
    """A compound of boxes: `parts` = [(size (x, y, z), centre, rotation about y in rad)]; the
    union's bounding box is `size`, centred on the origin."""
    halves = [[v / 2 for v in s] for s, _, _ in parts]
    centres = [list(c) for _, c, _ in parts]
    turns = [p.getQuaternionFromEuler((0.0, a, 0.0)) for _, _, a in parts]
    collision = dict(shapeTypes=[p.GEOM_BOX] * len(parts), halfExtents=halves,
                     collisionFramePositions=centres, collisionFrameOrientations=turns)
    visual = dict(shapeTypes=[p.GEOM_BOX] * len(parts), halfExtents=halves,
                  visualFramePositions=centres, visualFrameOrientations=turns)
    return Geometry(collision, visual, tuple(float(v) for v in size), compound=True)


def _arch(outer: float, wall: float, depth: float, segments: int = 7) -> Geometry:
    """A half ring standing like an arch (legs down), axis along y: `segments` boxes along the arc.

    Centred on its bounding box (outer diameter x depth x outer radius)."""
    mid = outer - wall / 2
    chord = 2 * outer * math.sin(math.pi / (2 * segments)) * 1.02  # outer chord, a hair long so the boxes meet
    parts = []
    for i in range(segments):
        angle = math.pi * (i + 0.5) / segments  # 0 = +x leg, pi = -x leg
        centre = (mid * math.cos(angle), 0.0, mid * math.sin(angle) - outer / 2)
        # the box's length (x) follows the tangent: rotated about y by -(angle - pi/2)
        parts.append(((chord, depth, wall), centre, -(angle - math.pi / 2)))
    return _box_parts(parts, (2 * outer, depth, outer))


def _piece(kind: str) -> Geometry:
    """A concave L, T or U piece, 3 cm tall, its bounding box centred on the origin: the box centre
    misses the material, and its arms are 2.5 cm wide."""
    arm, height = 0.025, 0.03
    if kind == "L":  # 9 x 6: a long arm along x at -y, a short one up the -x end
        parts = [((0.09, arm, height), (0.0, -0.03 + arm / 2, 0.0), 0.0),
                 ((arm, 0.06 - arm, height), (-0.045 + arm / 2, arm / 2, 0.0), 0.0)]
        return _box_parts(parts, (0.09, 0.06, height))
    if kind == "T":  # 9 x 7: the bar at +y, the stem down the middle
        parts = [((0.09, arm, height), (0.0, 0.035 - arm / 2, 0.0), 0.0),
                 ((arm, 0.07 - arm, height), (0.0, -arm / 2, 0.0), 0.0)]
        return _box_parts(parts, (0.09, 0.07, height))
    if kind == "U":  # 8 x 6: the base at -y, two arms up
        parts = [((0.08, arm, height), (0.0, -0.03 + arm / 2, 0.0), 0.0),
                 ((arm, 0.06 - arm, height), (-0.04 + arm / 2, arm / 2, 0.0), 0.0),
                 ((arm, 0.06 - arm, height), (0.04 - arm / 2, arm / 2, 0.0), 0.0)]
        return _box_parts(parts, (0.08, 0.06, height))
    raise ValueError(f"unknown piece {kind!r}")


def block_geometry(shape: str, s: float = 1.0) -> Geometry:
    """A `blocks` shape with every size times `s`. Nominal sizes (cm): cube 5; bar 10 x 5 x 5 and
    flat_bar 10 x 5 x 2.5 (lying), graspable across the 5 cm side only; plate 6.5 x 6.5 x 1.5 (its
    diagonal, 9.2, exceeds the opening: about +-15 deg around either side); cylinder 5 x 5 standing;
    arch: half ring 10 wide, 5 high, 4 deep (across its depth); triangular_prism: 5.5 equilateral
    section, 6.5 long, on a rectangular face; half_cylinder: 5 across, 10 long, flat face down."""
    if shape == "cube":
        return _box((0.05 * s,) * 3)
    if shape == "bar":
        return _box((0.10 * s, 0.05 * s, 0.05 * s))
    if shape == "flat_bar":
        return _box((0.10 * s, 0.05 * s, 0.025 * s))
    if shape == "plate":
        return _box((0.065 * s, 0.065 * s, 0.015 * s))
    if shape == "cylinder":
        return _cylinder(0.025 * s, 0.05 * s)
    if shape == "arch":
        return _arch(0.05 * s, 0.02 * s, 0.04 * s)
    if shape == "triangular_prism":
        return _prism(0.055 * s, 0.065 * s)
    if shape == "half_cylinder":
        return _half_cylinder(0.025 * s, 0.10 * s)
    raise ValueError(f"unknown block shape {shape!r}; blocks: {', '.join(BLOCK_SHAPES)}")


def train_geometry(shape: str, s: float = 1.0) -> Geometry:
    """A `train` shape (the earlier set): cube 4 cm, cuboid 6 x 3 x 3, cylinder 4 x 4.5 standing,
    triangular prism 4 section x 5 long, half-cylinder 5 across x 5 long."""
    if shape == "cube":
        return _box((0.04 * s,) * 3)
    if shape == "cuboid":
        return _box((0.06 * s, 0.03 * s, 0.03 * s))
    if shape == "cylinder":
        return _cylinder(0.02 * s, 0.045 * s)
    if shape == "triangular_prism":
        # Lying on a rectangular face, axis along x: the two triangular ends are the only
        # parallel faces, as on a real wedge; standing on a triangle it has none to grip.
        return _prism(0.04 * s, 0.05 * s)
    if shape == "half_cylinder":
        return _half_cylinder(0.025 * s, 0.05 * s)
    raise ValueError(f"unknown training shape {shape!r}")


def _cylinder(radius: float, height: float) -> Geometry:
    return Geometry(dict(shapeType=p.GEOM_CYLINDER, radius=radius, height=height),
                    dict(shapeType=p.GEOM_CYLINDER, radius=radius, length=height),
                    (2 * radius, 2 * radius, height))


def _prism(side: float, length: float) -> Geometry:
    vertices, indices = _extrusion(_triangle_section(side), length, "x")
    return Geometry(_mesh(vertices), _mesh(vertices, indices), (length, side, side * math.sqrt(3) / 2))


def _half_cylinder(radius: float, length: float) -> Geometry:
    vertices, indices = _extrusion(_half_disc(radius), length, "x")
    return Geometry(_mesh(vertices), _mesh(vertices, indices), (length, 2 * radius, radius))


def geometry_of(shape: str, family: str, rng: np.random.Generator | None = None, scale: float = 1.0) -> Geometry:
    """The named shape in `family` ('blocks' or 'train'), sizes jittered by `rng` when given (the
    family's own jitter) and times `scale`. A shape the family lacks comes from the other one."""
    known = BLOCK_SHAPES if family == "blocks" else TRAINING_SHAPES
    if shape not in known:
        family = "train" if family == "blocks" else "blocks"
    jitter = BLOCK_SIZE_JITTER if family == "blocks" else 0.10
    s = scale * (float(rng.uniform(1 - jitter, 1 + jitter)) if rng is not None else 1.0)
    return block_geometry(shape, s) if family == "blocks" else train_geometry(shape, s)


class ObjectFactory:
    """Creates scene objects of a set (`OBJECT_SETS`), of a named shape, or from a mesh file, in one
    PyBullet client."""

    def __init__(self, client: int, mesh_scaling: dict | None = None):
        self.client = client
        # (set, mesh id) -> scale that fits it into the set's size range; shared across world rebuilds
        self._mesh_scaling = {} if mesh_scaling is None else mesh_scaling

    def create(self, object_set: str, object_id: int, position, yaw: float, rng: np.random.Generator) -> SceneObject:
        """A random member of `object_set` at `position`, turned by `yaw`."""
        if object_set not in OBJECT_SETS:
            raise ValueError(f"object_set must be one of {OBJECT_SETS}, got {object_set!r}")
        orientation = p.getQuaternionFromEuler((0.0, 0.0, yaw))
        if object_set == "novel" or (object_set == "mixed" and rng.random() < 0.5):
            return self._create_random_urdf(int(rng.choice(NOVEL_MESH_IDS)), "novel", object_id, position, orientation)
        if object_set == "irregular" or (object_set == "blocks_irregular" and rng.random() < 0.5):
            if rng.random() < IRREGULAR_PIECE_PROBABILITY:
                kind = IRREGULAR_PIECES[int(rng.integers(len(IRREGULAR_PIECES)))]
                return self._create(_piece(kind), NOVEL_SHAPE, f"{kind}_piece_{object_id}", PIECE_COLOURS[kind],
                                    object_id, position, orientation)
            return self._create_random_urdf(int(rng.choice(IRREGULAR_MESH_IDS)), "irregular", object_id, position,
                                            orientation)
        shapes = TARGET_SHAPES_OF_SET[object_set]
        shape = shapes[int(rng.integers(len(shapes)))]
        return self.create_shape(shape, object_id, position, orientation, rng, FAMILY_OF_SET[object_set])

    def create_shape(self, shape: str, object_id: int, position, orientation, rng: np.random.Generator | None = None,
                     family: str = "blocks", scale: float = 1.0) -> SceneObject:
        """An object of a named shape (`blocks` sizes unless `family` is 'train'); `rng` jitters its
        sizes, none gives the nominal ones."""
        if shape == NOVEL_SHAPE or shape not in SHAPES:
            raise ValueError(f"no built-in shape {shape!r}; built-in: {', '.join(s for s in SHAPES if s != NOVEL_SHAPE)}")
        geometry = geometry_of(shape, family, rng, scale)
        return self._create(geometry, shape, f"{shape}_{object_id}", SHAPE_COLOURS[shape], object_id, position,
                            orientation)

    def create_from_file(self, path: Path, object_id: int, position, orientation, scale: float,
                         colour: tuple[float, float, float, float]) -> SceneObject:
        """A Wavefront .obj (its convex hull collides) or a .urdf, labelled by the file stem when that
        names a built-in shape, else `novel`."""
        path = Path(path)
        shape = path.stem if path.stem in SHAPES else NOVEL_SHAPE
        if path.suffix.lower() == ".urdf":
            body = p.loadURDF(str(path), position, orientation, globalScaling=scale, physicsClientId=self.client)
        else:
            collision = p.createCollisionShape(p.GEOM_MESH, fileName=str(path), meshScale=[scale] * 3,
                                               physicsClientId=self.client)
            visual = p.createVisualShape(p.GEOM_MESH, fileName=str(path), meshScale=[scale] * 3,
                                         physicsClientId=self.client)
            if collision < 0:
                raise ValueError(f"{path}: PyBullet could not read the mesh")
            body = p.createMultiBody(baseMass=OBJECT_MASS, baseCollisionShapeIndex=collision,
                                     baseVisualShapeIndex=visual, basePosition=position,
                                     baseOrientation=orientation, physicsClientId=self.client)
        p.changeDynamics(body, -1, mass=OBJECT_MASS, lateralFriction=1.0, physicsClientId=self.client)
        p.changeVisualShape(body, -1, rgbaColor=colour, physicsClientId=self.client)
        size, offset = self._local_box(body)
        return SceneObject(body, object_id, shape, f"{path.stem}_{object_id}", size, tuple(colour), offset)

    # --- internals ---------------------------------------------------------------------
    def _create(self, geometry: Geometry, shape: str, name: str, colour, object_id: int, position,
                orientation) -> SceneObject:
        client = self.client
        if geometry.compound:
            collision_id = p.createCollisionShapeArray(**geometry.collision, physicsClientId=client)
            visual_id = p.createVisualShapeArray(**geometry.visual, physicsClientId=client)
        else:
            collision_id = p.createCollisionShape(**geometry.collision, physicsClientId=client)
            visual_id = p.createVisualShape(**geometry.visual, rgbaColor=colour, physicsClientId=client)
        body = p.createMultiBody(
            baseMass=OBJECT_MASS, baseCollisionShapeIndex=collision_id, baseVisualShapeIndex=visual_id,
            basePosition=position, baseOrientation=orientation, physicsClientId=client,
        )
        if geometry.compound:
            p.changeVisualShape(body, -1, rgbaColor=colour, physicsClientId=client)
        p.changeDynamics(body, -1, lateralFriction=1.0, spinningFriction=0.001, rollingFriction=0.0001,
                         physicsClientId=client)
        return SceneObject(body, object_id, shape, name, geometry.size, tuple(colour))

    def _local_box(self, body: int):
        """(size, offset) of a body's bounding box in its own frame: measured with the body turned
        upright for a moment (its AABB is then the local box), then put back."""
        client = self.client
        position, orientation = p.getBasePositionAndOrientation(body, physicsClientId=client)
        p.resetBasePositionAndOrientation(body, position, (0, 0, 0, 1), physicsClientId=client)
        low, high = p.getAABB(body, physicsClientId=client)
        p.resetBasePositionAndOrientation(body, position, orientation, physicsClientId=client)
        size = tuple(float(v) for v in np.subtract(high, low))
        offset = tuple(float(v) for v in (np.add(high, low) / 2 - np.asarray(position)))
        return size, offset

    def _create_random_urdf(self, mesh_id: int, object_set: str, object_id: int, position, orientation) -> SceneObject:
        urdf = f"random_urdfs/{mesh_id:03d}/{mesh_id:03d}.urdf"
        key = (object_set, mesh_id)
        scaling = self._mesh_scaling.get(key)
        if scaling is None:  # measure once at unit scale, then scale into the set's size range
            probe = p.loadURDF(urdf, (0, 0, 5), physicsClientId=self.client)
            low, high = p.getAABB(probe, physicsClientId=self.client)
            p.removeBody(probe, physicsClientId=self.client)
            extent = np.subtract(high, low)
            if object_set == "irregular":
                footprint = IRREGULAR_FOOTPRINTS[(mesh_id // 10) % len(IRREGULAR_FOOTPRINTS)]
                height = IRREGULAR_MAX_HEIGHT
            else:
                footprint, height = NOVEL_MAX_FOOTPRINT, NOVEL_MAX_HEIGHT
            scaling = float(min(footprint / max(extent[0], extent[1]), height / extent[2]))
            self._mesh_scaling[key] = scaling
        body = p.loadURDF(urdf, position, orientation, globalScaling=scaling, physicsClientId=self.client)
        p.changeDynamics(body, -1, mass=OBJECT_MASS, lateralFriction=1.0, physicsClientId=self.client)
        colour = tuple(p.getVisualShapeData(body, physicsClientId=self.client)[0][7])
        size, offset = self._local_box(body)
        return SceneObject(body, object_id, NOVEL_SHAPE, f"random_urdf_{mesh_id:03d}", size, colour, offset)
