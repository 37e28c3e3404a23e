"""grasp_sim_node + heightmap_node over DDS: every object of /grasp_cell/scene is a bump in
/heightmap/depth at its marker's place, and the table around is flat."""

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import Image
from visualization_msgs.msg import Marker, MarkerArray

from cell_contract import names
from cell_contract.grid import HeightmapGrid
from cell_contract.images import image_to_numpy
from cell_contract.sim_time import to_nanoseconds
from node_process import node_process
from ros_probe import RosProbe

pytest.importorskip("pybullet")


def test_scene_objects_show_up_as_raised_cells(tmp_path):
    with node_process("grasp_sim_node.node", params={"seed": 3, "camera_rate": 2.0}, log_path=tmp_path / "sim.log"), \
            node_process("heightmap_node.node", log_path=tmp_path / "heightmap.log"):
        probe = RosProbe("heightmap_sim_probe")
        try:
            probe.subscribe(names.SCENE, MarkerArray, latched=True)
            probe.subscribe(names.HEIGHTMAP_DEPTH, Image)
            probe.subscribe("/heightmap_node/status", DiagnosticArray, latched=True)
            assert probe.wait_for(lambda: probe.messages[names.SCENE], 90), "no scene from grasp_sim_node"
            scene = probe.messages[names.SCENE][-1]
            scene_stamp = max(to_nanoseconds(m.header.stamp) for m in scene.markers)
            after = lambda: [m for m in probe.messages[names.HEIGHTMAP_DEPTH]  # noqa: E731
                             if to_nanoseconds(m.header.stamp) >= scene_stamp]
            assert probe.wait_for(after, 60), (tmp_path / "heightmap.log").read_text()[-2000:]
            heights = image_to_numpy(after()[0])
            probe.spin(1.5)  # the status follows at most a second later
            status = {kv.key: kv.value for kv in probe.messages["/heightmap_node/status"][-1].status[0].values}
            # The sim sends the latched pose after its first images: that frame waits, it is not lost.
            assert status["frames_dropped"] == "0", status
        finally:
            probe.close()

    grid = HeightmapGrid()
    objects = [m for m in scene.markers if m.action == Marker.ADD]
    assert objects, "the scene has no objects"
    rows, cols = np.indices(grid.shape)
    cx, cy = grid.cell_center(rows, cols)
    near_any = np.zeros(grid.shape, dtype=bool)
    checked = 0
    for marker in objects:
        x, y, z = marker.pose.position.x, marker.pose.position.y, marker.pose.position.z
        if not grid.workspace.contains(x, y):
            continue
        row, col = grid.cell_of(x, y)
        patch = heights[max(row - 2, 0): row + 3, max(col - 2, 0): col + 3]
        assert np.nanmax(patch) > max(0.01, z - 0.005), f"{marker.ns} {marker.id} at ({x:.3f}, {y:.3f}, {z:.3f})"
        reach = 0.5 * float(np.hypot(marker.scale.x, marker.scale.y)) + 0.02
        near_any |= np.hypot(cx - x, cy - y) < reach
        checked += 1
    assert checked >= 1
    table = heights[~near_any & np.isfinite(heights)]
    assert table.size > 0.5 * heights.size
    assert np.percentile(table, 99) < 0.002  # flat table, not a smear of raised cells
