"""The RealSense layout end to end, real processes over DDS: two cells with the same seed side by side.

- /cell: grasp_sim_node as ever (rgb8, 32FC1 metres, /camera/pose) -> heightmap_node on /camera/pose.
- /realsense: grasp_sim_node with camera_layout realsense (realsense-ros' topics, bgr8, 16UC1 millimetres,
  the pose only in /tf_static) -> heightmap_node on /tf with the RealSense remaps.

The camera streams are the same frames in the other encodings, and the heightmaps agree within the
16UC1 quantisation (stated below).
"""

import numpy as np
import pytest
from sensor_msgs.msg import CameraInfo, Image

from cell_contract import names
from cell_contract.images import depth_to_millimetres, image_to_numpy
from cell_contract.sim_time import to_nanoseconds
from node_process import node_process
from ros_probe import RosProbe

pytest.importorskip("tf2_msgs.msg", reason="`make` builds tf2_msgs")

SEED = 4
# A tilted camera: the table is not at a whole number of millimetres, and the chain's rotation is no 180 deg turn.
SIM = {"seed": SEED, "camera_rate": 1.0, "num_objects": 6, "camera_eye": [0.25, -0.12, 0.68],
       "camera_target": [0.5, 0.0, 0.0]}
HEIGHTMAP = {"workspace_z_min": -0.003}  # 16UC1 moves the table by up to 0.5 mm: msgs_doc/heightmap_node.md
# What 16UC1 costs, at this cell's camera (0.5 mm steps along the ray, the table ~0.7 m away):
HEIGHT_TOLERANCE_M = 0.001  # a cell set by the same surface in both
AGREEING_FRACTION = 0.99  # of the cells filled in both, within HEIGHT_TOLERANCE_M
OBJECTS_AGREEING_FRACTION = 0.97  # of the cells on objects (edges are a larger share of them)
MEDIAN_TOLERANCE_M = 0.0005
FILLED_DIFFERENTLY_FRACTION = 0.005  # cells filled in one heightmap and empty in the other
SAME_COLOUR_FRACTION = 0.98  # the winning point moves to a neighbour pixel at some edges


def full(namespace: str, name: str) -> str:
    return names.absolute(name, namespace)


@pytest.fixture(scope="module")
def cells(tmp_path_factory):
    logs = tmp_path_factory.mktemp("realsense")
    with node_process("grasp_sim_node.node", params=SIM, namespace="/cell", log_path=logs / "sim_cell.log"), \
         node_process("grasp_sim_node.node", params=dict(SIM, camera_layout="realsense"), namespace="/realsense",
                      log_path=logs / "sim_realsense.log"), \
         node_process("heightmap_node.node", params=dict(HEIGHTMAP, camera_pose_source="topic"), namespace="/cell",
                      log_path=logs / "heightmap_cell.log"), \
         node_process("heightmap_node.node", "--ros-args", *names.camera_remaps("realsense"), params=HEIGHTMAP,
                      namespace="/realsense", log_path=logs / "heightmap_realsense.log"):
        probe = RosProbe("realsense_layout_probe")
        try:
            for ns in ("/cell", "/realsense"):
                for topic in (names.HEIGHTMAP_DEPTH, names.HEIGHTMAP_COLOR):
                    probe.subscribe(full(ns, topic), Image)
            cell_color, cell_depth, _, _ = (full("/cell", t) for t in names.CAMERA_LAYOUTS["cell"])
            rs_color, rs_depth, rs_info, rs_depth_info = (full("/realsense", t) for t in names.CAMERA_LAYOUTS["realsense"])
            for topic in (cell_color, cell_depth, rs_color, rs_depth):
                probe.subscribe(topic, Image, depth=10)
            for topic in (rs_info, rs_depth_info):
                probe.subscribe(topic, CameraInfo, depth=10)
            yield probe, logs
        finally:
            probe.close()


def by_stamp(messages) -> dict:
    return {to_nanoseconds(m.header.stamp): m for m in messages}


def common_stamp(probe, topics, timeout=120.0) -> int:
    def common():
        stamps = [set(by_stamp(probe.messages[t])) for t in topics]
        return sorted(set.intersection(*stamps))
    assert probe.wait_for(lambda: bool(common()), timeout), {t: len(probe.messages[t]) for t in topics}
    return common()[0]


def test_the_realsense_layout_is_realsense_ros_topics_and_encodings(cells):
    probe, logs = cells
    cell_color, cell_depth = full("/cell", names.COLOR_IMAGE), full("/cell", names.DEPTH_IMAGE)
    rs_color, rs_depth, rs_info, rs_depth_info = (full("/realsense", t) for t in names.CAMERA_LAYOUTS["realsense"])
    stamp = common_stamp(probe, (cell_color, cell_depth, rs_color, rs_depth))
    color, depth = by_stamp(probe.messages[rs_color])[stamp], by_stamp(probe.messages[rs_depth])[stamp]
    assert (color.encoding, depth.encoding) == ("bgr8", "16UC1")
    assert color.header.frame_id == depth.header.frame_id == "camera_color_optical_frame"  # depth aligned to colour
    reference_rgb = image_to_numpy(by_stamp(probe.messages[cell_color])[stamp])
    assert np.array_equal(image_to_numpy(color), reference_rgb[:, :, ::-1])
    reference_depth = image_to_numpy(by_stamp(probe.messages[cell_depth])[stamp])
    millimetres = image_to_numpy(depth)
    assert np.array_equal(millimetres, depth_to_millimetres(reference_depth))
    assert 500 < np.median(millimetres[millimetres > 0]) < 1500  # millimetres, not metres
    assert probe.wait_for(lambda: probe.messages[rs_info] and probe.messages[rs_depth_info], 10)
    info, depth_info = probe.messages[rs_info][-1], probe.messages[rs_depth_info][-1]
    assert (info.width, info.height) == (color.width, color.height) and list(info.k) == list(depth_info.k)
    # No /camera/pose and nothing on the cell's own names: a RealSense publishes neither.
    assert probe.node.count_publishers(full("/realsense", names.CAMERA_POSE)) == 0
    assert probe.node.count_publishers(full("/realsense", names.COLOR_IMAGE)) == 0
    assert probe.node.count_publishers(full("/cell", names.CAMERA_POSE)) == 1


def test_heightmaps_from_realsense_and_tf_match_the_cells_within_16uc1_quantisation(cells):
    probe, logs = cells
    topics = [full(ns, t) for ns in ("/cell", "/realsense") for t in (names.HEIGHTMAP_DEPTH, names.HEIGHTMAP_COLOR)]
    stamp = common_stamp(probe, topics)
    cell_depth, cell_color, rs_depth, rs_color = (image_to_numpy(by_stamp(probe.messages[t])[stamp]) for t in topics)
    assert by_stamp(probe.messages[topics[2]])[stamp].header.frame_id == names.WORLD_FRAME

    both = np.isfinite(cell_depth) & np.isfinite(rs_depth)
    one = np.isfinite(cell_depth) ^ np.isfinite(rs_depth)
    difference = np.abs(cell_depth[both] - rs_depth[both])
    objects = (cell_depth[both] > 0.01) | (rs_depth[both] > 0.01)
    figures = {"filled_in_both": int(both.sum()), "filled_in_one": int(one.sum()),
               "within_1mm": float(np.mean(difference <= HEIGHT_TOLERANCE_M)),
               "objects_within_1mm": float(np.mean(difference[objects] <= HEIGHT_TOLERANCE_M)),
               "median_mm": 1e3 * float(np.median(difference)), "max_mm": 1e3 * float(difference.max()),
               "same_colour": float(np.mean(np.all(cell_color[both] == rs_color[both], axis=1)))}
    assert both.mean() > 0.9, figures  # the table fills the workspace
    assert (np.nanmax(cell_depth) > 0.02) and (np.nanmax(rs_depth) > 0.02), figures  # objects stand up in both
    assert figures["within_1mm"] >= AGREEING_FRACTION, figures
    assert figures["objects_within_1mm"] >= OBJECTS_AGREEING_FRACTION, figures
    assert figures["median_mm"] <= 1e3 * MEDIAN_TOLERANCE_M, figures
    assert one.mean() <= FILLED_DIFFERENTLY_FRACTION, figures
    assert figures["same_colour"] >= SAME_COLOUR_FRACTION, figures
    print("realsense layout vs cell layout:", figures)
