"""The objects of the cell: five primitive training shapes and held-out novel meshes.

Training shapes are built from collision primitives and convex meshes (2-6 cm across so
the Panda's 8 cm opening can take them); novel objects are the pybullet_data
`random_urdfs` meshes whose number ends in 0, scaled to the same size range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from cell_contract.shapes import NOVEL_SHAPE, OBJECT_SETS, SHAPES, TRAINING_SHAPES  # noqa: F401  (re-exported)

# The targets a retargeting scene draws from: the set's named shapes (the novel meshes share one
# label, which only the all-novel set offers as a target).
TARGET_SHAPES_OF_SET = {"train": TRAINING_SHAPES, "novel": (NOVEL_SHAPE,), "mixed": TRAINING_SHAPES}
NOVEL_MESH_IDS = tuple(range(0, 1000, 10))  # random_urdfs/000, 010, ..., 990
NOVEL_MAX_FOOTPRINT = 0.05  # metres, largest horizontal extent after scaling
NOVEL_MAX_HEIGHT = 0.05

SHAPE_COLOURS = {  # RGBA, one distinct colour per training shape
    "cube": (0.85, 0.15, 0.15, 1.0),
    "cuboid": (0.15, 0.55, 0.90, 1.0),
    "cylinder": (0.20, 0.75, 0.25, 1.0),
    "triangular_prism": (0.95, 0.75, 0.10, 1.0),
    "half_cylinder": (0.65, 0.30, 0.85, 1.0),
}


@dataclass
class SceneObject:
    body: int
    object_id: int  # stable id within the scene (marker id)
    shape: str
    name: str
    scale: tuple[float, float, float]  # bounding size (x, y, z) in metres, for markers
    colour: tuple[float, float, float, float]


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


def _shape_geometry(shape: str, rng: np.random.Generator):
    """(collision kwargs, visual kwargs, bounding size) of one training shape, sizes jittered +-10 %."""
    s = float(rng.uniform(0.9, 1.1))
    if shape == "cube":
        half = [0.02 * s] * 3
        geometry = dict(shapeType=p.GEOM_BOX, halfExtents=half)
        return geometry, geometry, tuple(2 * h for h in half)
    if shape == "cuboid":
        half = [0.03 * s, 0.015 * s, 0.015 * s]
        geometry = dict(shapeType=p.GEOM_BOX, halfExtents=half)
        return geometry, geometry, tuple(2 * h for h in half)
    if shape == "cylinder":
        radius, height = 0.02 * s, 0.045 * s
        return (dict(shapeType=p.GEOM_CYLINDER, radius=radius, height=height),
                dict(shapeType=p.GEOM_CYLINDER, radius=radius, length=height),
                (2 * radius, 2 * radius, height))
    if shape == "triangular_prism":
        # Lying on a rectangular face, axis along x: the two triangular ends are the only
        # parallel faces, as on a real wedge; standing on a triangle it has none to grip.
        side, length = 0.04 * s, 0.05 * s
        vertices, indices = _extrusion(_triangle_section(side), length, "x")
        return _mesh(vertices), _mesh(vertices, indices), (length, side, side * math.sqrt(3) / 2)
    if shape == "half_cylinder":
        radius, length = 0.025 * s, 0.05 * s
        vertices, indices = _extrusion(_half_disc(radius), length, "x")
        return _mesh(vertices), _mesh(vertices, indices), (length, 2 * radius, radius)
    raise ValueError(f"unknown training shape {shape!r}")


def _mesh(vertices, indices=None):
    """Collision meshes are convex hulls of their vertices; visual meshes need triangles."""
    geometry = dict(shapeType=p.GEOM_MESH, vertices=vertices)
    if indices is not None:
        geometry["indices"] = indices
    return geometry


class ObjectFactory:
    """Creates scene objects of a set ('train', 'novel' or 'mixed') in one PyBullet client."""

    def __init__(self, client: int, novel_scaling: dict[int, float] | None = None):
        self.client = client
        # mesh id -> scale that fits it into the size range; shared across world rebuilds
        self._novel_scaling = {} if novel_scaling is None else novel_scaling

    def create(self, object_set: str, object_id: int, position, yaw: float, rng: np.random.Generator) -> SceneObject:
        if object_set not in OBJECT_SETS:
            raise ValueError(f"object_set must be one of {OBJECT_SETS}, got {object_set!r}")
        novel = object_set == "novel" or (object_set == "mixed" and rng.random() < 0.5)
        orientation = p.getQuaternionFromEuler((0.0, 0.0, yaw))
        if novel:
            return self._create_novel(int(rng.choice(NOVEL_MESH_IDS)), object_id, position, orientation)
        shape = TRAINING_SHAPES[int(rng.integers(len(TRAINING_SHAPES)))]
        return self.create_training(shape, object_id, position, orientation, rng)

    def create_training(self, shape: str, object_id: int, position, orientation, rng: np.random.Generator) -> SceneObject:
        collision, visual, size = _shape_geometry(shape, rng)
        colour = SHAPE_COLOURS[shape]
        collision_id = p.createCollisionShape(**collision, physicsClientId=self.client)
        visual_id = p.createVisualShape(**visual, rgbaColor=colour, physicsClientId=self.client)
        body = p.createMultiBody(
            baseMass=0.08, baseCollisionShapeIndex=collision_id, baseVisualShapeIndex=visual_id,
            basePosition=position, baseOrientation=orientation, physicsClientId=self.client,
        )
        p.changeDynamics(body, -1, lateralFriction=1.0, spinningFriction=0.001, rollingFriction=0.0001,
                         physicsClientId=self.client)
        return SceneObject(body, object_id, shape, f"{shape}_{object_id}", size, colour)

    def _create_novel(self, mesh_id: int, object_id: int, position, orientation) -> SceneObject:
        urdf = f"random_urdfs/{mesh_id:03d}/{mesh_id:03d}.urdf"
        scaling = self._novel_scaling.get(mesh_id)
        if scaling is None:  # measure once at unit scale, then scale into the size range
            probe = p.loadURDF(urdf, (0, 0, 5), physicsClientId=self.client)
            low, high = p.getAABB(probe, physicsClientId=self.client)
            p.removeBody(probe, physicsClientId=self.client)
            extent = np.subtract(high, low)
            scaling = float(min(NOVEL_MAX_FOOTPRINT / max(extent[0], extent[1]), NOVEL_MAX_HEIGHT / extent[2]))
            self._novel_scaling[mesh_id] = scaling
        body = p.loadURDF(urdf, position, orientation, globalScaling=scaling, physicsClientId=self.client)
        p.changeDynamics(body, -1, mass=0.08, lateralFriction=1.0, physicsClientId=self.client)
        low, high = p.getAABB(body, physicsClientId=self.client)
        colour = tuple(p.getVisualShapeData(body, physicsClientId=self.client)[0][7])
        size = tuple(float(v) for v in np.subtract(high, low))
        return SceneObject(body, object_id, NOVEL_SHAPE, f"random_urdf_{mesh_id:03d}", size, colour)
