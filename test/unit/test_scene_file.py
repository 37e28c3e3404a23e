"""Scene files: the parser (pure) on good and bad lines, and scene files placed in the real sim."""

import math

import pytest

from cell_contract.grid import Workspace
from grasp_sim_node.scene_file import SceneFileError, parse_scene_file, parse_scene_text

GOOD = """\
# two blocks and a mesh
bar      0.95 0.50 0.10   0.50  0.00  0.025   0 0 1.5708
cube     1 0 0            0.40 -0.10  0.025   0.1 -0.2 0.3   1.2   # trailing comment

meshes/piece.obj 0.5 0.5 0.5  0.60 0.10 0.03  0 0 0
"""


def write(tmp_path, text, name="scene.txt"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_good_lines_parse_with_comments_blank_lines_and_optional_scale(tmp_path):
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "piece.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\n")
    entries = parse_scene_file(write(tmp_path, GOOD))
    assert [e.mesh for e in entries] == ["bar", "cube", "meshes/piece.obj"]
    assert [e.line for e in entries] == [2, 3, 5]
    bar, cube, piece = entries
    assert bar.mesh_path is None and bar.colour == (0.95, 0.5, 0.1, 1.0) and bar.position == (0.5, 0.0, 0.025)
    assert bar.rpy == (0.0, 0.0, 1.5708) and bar.scale == 1.0
    assert cube.scale == 1.2 and cube.rpy == (0.1, -0.2, 0.3)
    assert piece.mesh_path == (tmp_path / "meshes" / "piece.obj").resolve()  # relative to the scene file


@pytest.mark.parametrize("line, message", [
    ("bar 1 0 0 0.5 0 0.03 0 0", "(10 or 11 fields), got 9"),
    ("bar 1 0 0 0.5 0 0.03 0 0 0 1 7", "(10 or 11 fields), got 12"),
    ("bar 1 0 zero 0.5 0 0.03 0 0 0", "B is not a number: 'zero'"),
    ("bar 1 0 0 0.5 0 0.03 0 nan 0", "PITCH is not finite"),
    ("bar 1.5 0 0 0.5 0 0.03 0 0 0", "R = 1.5 is outside [0, 1]"),
    ("bar 1 0 0 0.5 0 0.03 0 0 0 0", "SCALE = 0.0 must be > 0"),
    ("bar 1 0 0 0.9 0 0.03 0 0 0", "outside the workspace"),
    ("bar 1 0 0 0.5 0.3 0.03 0 0 0", "outside the workspace"),
    ("bar 1 0 0 0.5 0 -0.1 0 0 0", "outside the workspace"),
    ("banana 1 0 0 0.5 0 0.03 0 0 0", "neither a built-in shape"),
    ("novel 1 0 0 0.5 0 0.03 0 0 0", "neither a built-in shape"),  # a label, not a shape to build
    ("missing.obj 1 0 0 0.5 0 0.03 0 0 0", "does not exist"),
])
def test_a_bad_line_is_an_error_naming_the_file_and_line(tmp_path, line, message):
    path = write(tmp_path, f"# header\ncube 1 0 0 0.4 0 0.025 0 0 0\n{line}\n")
    with pytest.raises(SceneFileError) as error:
        parse_scene_file(path)
    assert str(error.value).startswith(f"{path}:3: ") and message in str(error.value)


def test_empty_and_unreadable_files_are_errors(tmp_path):
    with pytest.raises(SceneFileError, match="no objects"):
        parse_scene_file(write(tmp_path, "# nothing\n\n"))
    with pytest.raises(SceneFileError, match="cannot read"):
        parse_scene_file(tmp_path / "absent.txt")


def test_the_workspace_checked_is_the_one_given():
    text = "cube 1 0 0 1.5 0 0.025 0 0 0\n"
    with pytest.raises(SceneFileError, match="outside the workspace"):
        parse_scene_text(text, "s.txt", None)
    (entry,) = parse_scene_text(text, "s.txt", None, Workspace(1.0, 2.0, -0.5, 0.5, -0.01, 0.5))
    assert math.isclose(entry.position[0], 1.5)
