"""Malformed input never kills scripted_policy_node: 1000 fuzzed messages on each subscription of its two kinds
of mode (`heuristic`: heightmap metadata and depth, outcomes; `colour`: the scene markers, the target shape,
metadata, outcomes), then it still does its job: the highest box of a good heightmap, the target-coloured box
of a good scene.

Every round also sends a grasp outcome stamped 0, so the node is never left waiting for the outcome of its
last command and acts on the hostile states (not only on the validation in front of them). Paced by
`RosProbe.barrier`, as the other fuzz tests are."""

from __future__ import annotations

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import MapMetaData
from sensor_msgs.msg import Image
from std_msgs.msg import String
from visualization_msgs.msg import Marker, MarkerArray

from cell_contract import names
from cell_contract.grid import HeightmapGrid, Workspace
from cell_contract.images import numpy_to_image
from cell_contract.messages import grid_to_metadata
from cell_contract.outcome import Outcome, to_status
from cell_contract.qos import stream_qos
from cell_contract.shapes import SHAPE_COLOURS
from cell_contract.sim_time import to_nanoseconds
from grasp_cell.bench.fuzz_messages import fuzz_heightmap, fuzz_metadata, fuzz_outcome, fuzz_scene, fuzz_target
from node_process import node_process
from ros_probe import RosProbe

MESSAGES_PER_TOPIC = 1000
GRID = HeightmapGrid(Workspace(), 0.002)  # the cell's default grid
GOOD_SEC = 10**6  # the stamp of the good states after the fuzz


def release() -> DiagnosticArray:
    """A grasp outcome stamped 0 that ends its scene: the node stops waiting and acts on the next state."""
    return DiagnosticArray(status=[to_status(Outcome("grasp", True, "executed", scene_reset=True))])


def fuzz_depth(rng: np.random.Generator) -> Image:
    return fuzz_heightmap(rng, GRID.shape)


def box_marker(object_id: int, x: float, y: float, colour) -> Marker:
    marker = Marker(id=object_id, action=Marker.ADD, type=Marker.CUBE, ns="box")
    marker.header.frame_id = names.WORLD_FRAME
    marker.header.stamp = Time(sec=GOOD_SEC)
    marker.pose.position.x, marker.pose.position.y, marker.pose.position.z = x, y, 0.02
    marker.pose.orientation.w = 1.0
    marker.scale.x = marker.scale.y = marker.scale.z = 0.04
    marker.color.r, marker.color.g, marker.color.b, marker.color.a = colour
    return marker


@pytest.mark.parametrize("mode", ["heuristic", "colour"])
def test_thousand_fuzzed_messages_per_subscription_then_a_good_grasp(tmp_path, mode):
    log = tmp_path / "scripted_policy.log"
    with node_process("scripted_policy_node.node", params={"mode": mode}, log_path=log) as process:
        probe = RosProbe(f"scripted_policy_fuzzer_{mode}")
        try:
            commands: list[PoseStamped] = []
            probe.node.create_subscription(PoseStamped, names.GRASP_COMMAND, commands.append, stream_qos(1000))
            meta_pub = probe.publisher(names.HEIGHTMAP_METADATA, MapMetaData, latched=True)
            outcome_pub = probe.publisher(names.OUTCOME, DiagnosticArray)
            state_pub = (probe.publisher(names.SCENE, MarkerArray, latched=True) if mode == "colour"
                         else probe.publisher(names.HEIGHTMAP_DEPTH, Image))
            target_pub = probe.publisher(names.TARGET_SHAPE, String, latched=True) if mode == "colour" else None
            for pub in (meta_pub, outcome_pub, state_pub) + ((target_pub,) if target_pub else ()):
                assert probe.wait_for_subscribers(pub, 60), f"the node never subscribed: {log.read_text()[-2000:]}"
            barrier = probe.barrier("scripted_policy", log=log)

            rng = np.random.default_rng(7 if mode == "colour" else 8)
            good = grid_to_metadata(GRID)
            for i in range(MESSAGES_PER_TOPIC):
                meta_pub.publish(fuzz_metadata(rng, good))
                outcome_pub.publish(fuzz_outcome(rng))
                outcome_pub.publish(release())
                if target_pub is not None:
                    target_pub.publish(String(data=fuzz_target(rng)))
                state_pub.publish(fuzz_scene(rng) if mode == "colour" else fuzz_depth(rng))
                barrier()
                if i % 100 == 0:
                    assert process.poll() is None, log.read_text()[-3000:]
            assert process.poll() is None, log.read_text()[-3000:]
            text = log.read_text()
            assert "Traceback" not in text, text[-3000:]
            acted = len(commands)
            assert acted >= 20, f"the node acted on only {acted} hostile states"

            # --- its job: a good grid and a good state -> the grasp the rule gives ------------------------
            meta_pub.publish(good)
            if mode == "colour":
                target_pub.publish(String(data="cube"))
                state = MarkerArray(markers=[box_marker(1001, 0.62, -0.12, SHAPE_COLOURS["cylinder"]),
                                             box_marker(1002, 0.45, 0.10, SHAPE_COLOURS["cube"])])
                expected = (0.45, 0.10)
            else:
                depth = np.full(GRID.shape, np.nan, np.float32)
                depth[100:110, 60:70] = 0.05
                state = numpy_to_image(depth, "32FC1", Time(sec=GOOD_SEC), names.WORLD_FRAME)
                expected = GRID.cell_center(104.5, 64.5)
            barrier()
            good_commands = []
            for _ in range(3):  # a fuzzed state offered again may take the first release: then the next one
                outcome_pub.publish(release())
                state_pub.publish(state)
                probe.wait_for(lambda: any(to_nanoseconds(c.header.stamp) == GOOD_SEC * 10**9 for c in commands[acted:]), 5)
                good_commands = [c for c in commands[acted:] if to_nanoseconds(c.header.stamp) == GOOD_SEC * 10**9]
                if good_commands:
                    break
            assert good_commands, f"no grasp for a good state after the fuzz: {log.read_text()[-3000:]}"
            position = good_commands[0].pose.position
            assert good_commands[0].header.frame_id == names.WORLD_FRAME
            assert abs(position.x - expected[0]) <= 0.012 and abs(position.y - expected[1]) <= 0.012, (position, expected)
            assert process.poll() is None
            warnings = sum(line.count("[WARN]") for line in log.read_text().splitlines())
            assert 0 < warnings < 400, f"{warnings} warning lines: rejections are logged, throttled"
            print(f"{mode}: acted on {acted} hostile states, {warnings} warning lines")
        finally:
            probe.close()
