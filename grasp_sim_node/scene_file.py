"""Scene files: a fixed arrangement of objects, one per line (pure Python, no PyBullet).

    # comment; blank lines are ignored
    MESH R G B X Y Z ROLL PITCH YAW [SCALE]

MESH is a built-in shape name (`cell_contract.shapes.SHAPES`, `blocks` sizes) or the path of a
Wavefront `.obj` or a `.urdf`, relative to the scene file. R G B in [0, 1]. X Y Z: where the
object's origin goes in `world` (m); a built-in shape's origin is the centre of its bounding box.
ROLL PITCH YAW: fixed-axis angles in rad, exactly `p.getQuaternionFromEuler((roll, pitch, yaw))`.
SCALE: an optional uniform scale (> 0, default 1). The format is documented in
msgs_doc/grasp_sim_node.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from cell_contract.grid import Workspace
from cell_contract.shapes import NOVEL_SHAPE, SHAPES

MESH_SUFFIXES = (".obj", ".urdf")
BUILT_IN_SHAPES = tuple(s for s in SHAPES if s != NOVEL_SHAPE)


class SceneFileError(ValueError):
    """A scene file that cannot be read, or a line of it that is wrong; the message names both."""


@dataclass(frozen=True)
class SceneEntry:
    mesh: str  # as written
    mesh_path: Path | None  # the resolved file, None for a built-in shape
    colour: tuple[float, float, float, float]
    position: tuple[float, float, float]
    rpy: tuple[float, float, float]
    scale: float
    line: int


def parse_scene_line(text: str, base_dir: Path, workspace: Workspace) -> SceneEntry | None:
    """One line: a SceneEntry, or None for a blank or comment line. Raises ValueError saying what is
    wrong (without the file and line: `parse_scene_text` adds them)."""
    text = text.split("#", 1)[0].strip()
    if not text:
        return None
    fields = text.split()
    if len(fields) not in (10, 11):
        raise ValueError(f"expected MESH R G B X Y Z ROLL PITCH YAW [SCALE] (10 or 11 fields), got {len(fields)}")
    mesh, numbers = fields[0], fields[1:]
    values = []
    for name, field in zip(("R", "G", "B", "X", "Y", "Z", "ROLL", "PITCH", "YAW", "SCALE"), numbers):
        try:
            value = float(field)
        except ValueError:
            raise ValueError(f"{name} is not a number: {field!r}") from None
        if not math.isfinite(value):
            raise ValueError(f"{name} is not finite: {field!r}")
        values.append(value)
    colour, position, rpy = values[0:3], values[3:6], values[6:9]
    scale = values[9] if len(values) == 10 else 1.0
    for name, value in zip("RGB", colour):
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"{name} = {value} is outside [0, 1]")
    if scale <= 0:
        raise ValueError(f"SCALE = {scale} must be > 0")
    if not workspace.contains(*position):
        raise ValueError(f"position ({position[0]}, {position[1]}, {position[2]}) is outside the workspace "
                         f"x[{workspace.x_min}, {workspace.x_max}) y[{workspace.y_min}, {workspace.y_max}) "
                         f"z[{workspace.z_min}, {workspace.z_max})")
    mesh_path = None
    if mesh not in BUILT_IN_SHAPES:
        if Path(mesh).suffix.lower() not in MESH_SUFFIXES:
            raise ValueError(f"MESH {mesh!r} is neither a built-in shape ({', '.join(BUILT_IN_SHAPES)}) "
                             f"nor a {' or '.join(MESH_SUFFIXES)} file")
        mesh_path = (base_dir / mesh).resolve()
        if not mesh_path.is_file():
            raise ValueError(f"mesh file {mesh_path} does not exist")
    return SceneEntry(mesh, mesh_path, (*colour, 1.0), tuple(position), tuple(rpy), scale, 0)


def parse_scene_text(text: str, source: str, base_dir: Path, workspace: Workspace = Workspace()) -> list[SceneEntry]:
    """Every object of a scene file's text; `source` names the file in errors."""
    entries = []
    for number, line in enumerate(text.splitlines(), start=1):
        try:
            entry = parse_scene_line(line, base_dir, workspace)
        except ValueError as error:
            raise SceneFileError(f"{source}:{number}: {error}") from None
        if entry is not None:
            entries.append(SceneEntry(entry.mesh, entry.mesh_path, entry.colour, entry.position, entry.rpy,
                                      entry.scale, number))
    if not entries:
        raise SceneFileError(f"{source}: no objects (every line is blank or a comment)")
    return entries


def parse_scene_file(path: str | Path, workspace: Workspace = Workspace()) -> list[SceneEntry]:
    """Every object of the scene file at `path`; SceneFileError naming the file (and line) when wrong."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise SceneFileError(f"{path}: cannot read the scene file: {error}") from None
    return parse_scene_text(text, str(path), path.resolve().parent, workspace)
