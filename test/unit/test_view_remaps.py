"""`grasp_cell view --remap`: a topic read under another name, relative names under the cell's namespace."""

import pytest

pytest.importorskip("rerun", reason="the view extra (pip install .[view]; make test installs it)")

from cell_contract import names  # noqa: E402
from grasp_cell.view.live import parse_remaps, resolved  # noqa: E402


def test_a_remap_moves_one_topic_and_keeps_the_namespace_rule():
    remaps = parse_remaps(["camera/color/image_raw:=/my_camera/rgb", "/policy/q_maps:=learner/q_maps"])
    assert resolved(names.COLOR_IMAGE, "/cell_1", remaps) == "/my_camera/rgb"  # absolute: as given
    assert resolved(names.Q_MAPS, "/cell_1", remaps) == "/cell_1/learner/q_maps"  # relative: under the cell
    assert resolved(names.HEIGHTMAP_COLOR, "/cell_1", remaps) == "/cell_1/heightmap/color"
    assert resolved(names.HEIGHTMAP_COLOR, "", remaps) == "/heightmap/color"


@pytest.mark.parametrize("bad", ["camera/color/image_raw", "no/such/topic:=/x", "heightmap/color:="])
def test_a_bad_remap_is_refused_with_the_names_it_takes(bad):
    with pytest.raises(ValueError, match="expected NAME:=NEW_NAME"):
        parse_remaps([bad])
