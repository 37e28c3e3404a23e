"""The viewer's CellLog on messages built here, into an .rrd read back with Rerun's reader: where each goes, the
attempt timeline, and a bad message refused with its reason."""

import math

import numpy as np
import pytest

pytest.importorskip("rerun", reason="the view extra (pip install .[view]; make test installs it)")

import rerun as rr  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402

from cell_contract import names  # noqa: E402
from cell_contract.images import numpy_to_image  # noqa: E402
from cell_contract.messages import pose_stamped  # noqa: E402
from cell_contract.outcome import Outcome, to_status  # noqa: E402
from cell_contract.sim_time import to_time_msg  # noqa: E402
from grasp_cell.view.cell_log import CellLog, describe  # noqa: E402
from grasp_cell.view.offline import split_topic  # noqa: E402
from rrd_probe import read_rrd  # noqa: E402


def outcome_message(outcome: Outcome, stamp_s: float) -> DiagnosticArray:
    array = DiagnosticArray(status=[to_status(outcome)])
    array.header.stamp = to_time_msg(stamp_s)
    return array


def test_messages_land_on_their_entities_and_outcomes_move_the_attempt_timeline(tmp_path):
    rec = rr.RecordingStream("grasp_cell_test")
    path = tmp_path / "cell.rrd"
    rec.save(str(path))
    log = CellLog(rec, "cell_1")
    layers = np.random.default_rng(0).random((224, 224, 3)).astype(np.float32)
    log.on_message(names.Q_MAPS, numpy_to_image(layers, "32FC3", to_time_msg(1.0), names.WORLD_FRAME))
    log.on_message(names.GRASP_COMMAND, pose_stamped(0.5011, 0.0011, 0.02, 0.3, stamp=to_time_msg(1.0)))
    log.on_message(names.OUTCOME, outcome_message(Outcome("grasp", True, attempt=1, success=True, object_shape="cube",
                                                          lifted_shapes="cube", x=0.5, y=0.0, z=0.02, yaw=0.3), 2.0))
    log.on_message(names.OUTCOME, outcome_message(Outcome("push", False, message="out of the workspace"), 2.5))
    with pytest.raises(ValueError, match="32FC3"):
        log.on_message(names.Q_MAPS, numpy_to_image(layers[..., 0], "32FC1"))
    rec.flush()
    rec.disconnect()
    entities = read_rrd(path, extra=("positions",))
    assert entities["/cell_1/q_maps/grasp"].values["format"][0]["width"] == 224
    assert entities["/cell_1/outcomes"].values["text"] == ["grasp #1: lifted cube; 0 objects left",
                                                         "push rejected: out of the workspace"]
    assert entities["/cell_1/outcomes"].values["level"] == ["INFO", "WARN"]
    assert entities["/cell_1/outcomes"].times["attempt"] == [1, 1]
    assert entities["/cell_1/outcomes"].times["sim_time"] == [2_000_000_000, 2_500_000_000]
    assert entities["/cell_1/q_maps/chosen"].times["attempt"] == [0]  # decided before the outcome came
    # the command on the heightmap: the grid's column = x, row = y (the default grid: 2 mm cells from (0.276, -0.224))
    assert entities["/cell_1/heightmap/color/action"].values["positions"] == [pytest.approx([112.5, 112.5])]
    grasp = entities["/cell_1/world/action"].values["positions"]
    assert grasp == [pytest.approx([0.5011, 0.0011, 0.02])]

def test_a_non_finite_action_is_refused():
    log = CellLog(rr.RecordingStream("grasp_cell_test"), "")
    with pytest.raises(ValueError, match="not finite"):
        log.log_action("grasp", math.nan, 0.0, 0.0, 0.0)


def test_outcomes_read_as_a_person_would_say_them():
    double = Outcome("grasp", True, attempt=4, success=True, object_shape="cube", lifted_shapes="cube,arch",
                     double_lift=True, objects_remaining=2, scene_reset=True, reset_reason="cleared")
    assert describe(double) == "grasp #4: lifted cube,arch (double lift); 2 objects left; scene reset (cleared)"
    assert describe(Outcome("push", True, success=False, objects_remaining=5)) == "push: moved nothing; 5 objects left"


def test_a_bags_topics_split_into_cell_and_name():
    relative = (names.COLOR_IMAGE, names.COLOR_IMAGE_COMPRESSED, names.Q_MAP, names.Q_MAPS)
    assert split_topic("/cell_0/camera/color/image_raw/compressed", relative) == ("cell_0",
                                                                                  names.COLOR_IMAGE_COMPRESSED)
    assert split_topic("/camera/color/image_raw", relative) == ("", names.COLOR_IMAGE)
    assert split_topic("/a/b/policy/q_maps", relative) == ("a/b", names.Q_MAPS)
    assert split_topic("/rosout", relative) is None


def test_the_viewer_page_names_every_entity():
    from pathlib import Path

    from grasp_cell.view.cell_log import ENTITIES

    page = (Path(__file__).resolve().parents[2] / "msgs_doc" / "viewer.md").read_text()
    assert [entity for entity in ENTITIES if f"| `{entity}` |" not in page] == []
