"""Copies of pybullet_data's URDFs with nothing to render, for the cell's own client (see backdrop.py).

TinyRenderer draws a link's collision shapes when it has no visual shape, so "nothing to render" means a copy
whose every visual geometry is a mesh of one degenerate triangle, which covers no pixel; collision shapes,
inertials and joints are the original's. The arm loads its copy here, the backdrop renders the original.
"""

from __future__ import annotations

import atexit
import functools
import hashlib
import os
import shutil
import stat
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import pybullet_data

from cell_contract.files import atomic_write_text

DEGENERATE_TRIANGLE_OBJ = "v 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\n"


@functools.cache
def _urdf_directory() -> Path:
    """This user's directory for the copies, shared by all their cells. Every file in it is named by its
    content and written atomically, so cells started side by side write the same bytes to the same names,
    and a cell killed outright leaves nothing of its own behind (a directory per process would outlive
    every SIGKILL). A directory of that name that is not this user's own, or is writable by others, is not
    trusted: the process then uses a private one, removed at exit."""
    shared = Path(tempfile.gettempdir()) / f"grasp_cell_urdf-{os.getuid()}"
    try:
        shared.mkdir(mode=0o700, exist_ok=True)
        info = shared.lstat()
        if stat.S_ISDIR(info.st_mode) and info.st_uid == os.getuid() and not info.st_mode & 0o022:
            return shared
    except OSError:
        pass
    private = Path(tempfile.mkdtemp(prefix="grasp_cell_urdf_"))
    atexit.register(shutil.rmtree, private, True)
    return private


def _content_file(stem: str, suffix: str, text: str) -> Path:
    """`stem-<hash of text>suffix` in the directory, (re)written if it is not there: a temp cleaner may have
    removed it since the last call, and a world rebuild loads it again."""
    path = _urdf_directory() / f"{stem}-{hashlib.sha256(text.encode()).hexdigest()[:16]}{suffix}"
    if not path.is_file():
        atomic_write_text(path, text)
    return path


@functools.cache
def _invisible_urdf_text(name: str) -> str:
    source = Path(pybullet_data.getDataPath()) / name
    nothing = _content_file("degenerate_triangle", ".obj", DEGENERATE_TRIANGLE_OBJ)
    tree = ET.parse(source)
    for mesh in tree.iter("mesh"):
        filename = mesh.get("filename", "")
        relative = filename[len("package://"):] if filename.startswith("package://") else filename
        if not Path(relative).is_absolute():
            mesh.set("filename", str((source.parent / relative).resolve()))
    for visual in tree.iter("visual"):
        geometry = visual.find("geometry")
        if geometry is not None:
            geometry.clear()
            ET.SubElement(geometry, "mesh", filename=str(nothing))
    return ET.tostring(tree.getroot(), encoding="unicode")


def invisible_urdf(name: str) -> str:
    """Path of a copy of pybullet_data's `name` with nothing to render: every visual geometry becomes one
    zero-area triangle (a visual shape, so no fall-back to drawing the collision shapes, and no pixel
    to fill). Mesh paths are made absolute, so the copy can live outside pybullet_data."""
    text = _invisible_urdf_text(name)
    _content_file("degenerate_triangle", ".obj", DEGENERATE_TRIANGLE_OBJ)  # the copy's mesh, if cleaned away
    return str(_content_file(Path(name.replace("/", "_")).stem, ".urdf", text))
