"""Malformed input never kills heightmap_node: 1000 fuzzed messages on each of its four
subscriptions, then it still turns a good frame into the right heightmap."""

import numpy as np

from grasp_cell.bench.fuzz_messages import fuzz_camera_info, fuzz_image, fuzz_pose
from node_process import node_process
from ros_probe import RosProbe
from test_heightmap_node import TOPIC_POSE, Camera, pose_msg

MESSAGES_PER_TOPIC = 1000


def test_thousand_fuzzed_messages_per_topic(tmp_path):
    log = tmp_path / "heightmap_node.log"
    with node_process("heightmap_node.node", params=TOPIC_POSE, log_path=log) as process:
        probe = RosProbe("heightmap_fuzzer")
        try:
            camera = Camera(probe)
            barrier = probe.barrier("heightmap_node", log=log)
            rng = np.random.default_rng(11)
            for i in range(MESSAGES_PER_TOPIC):
                camera.color.publish(fuzz_image(rng))
                camera.depth.publish(fuzz_image(rng))
                camera.info.publish(fuzz_camera_info(rng))
                camera.pose.publish(fuzz_pose(rng))
                barrier()  # paced by the node: its readers are never overrun, every message is handled
                if i % 100 == 0:
                    assert process.poll() is None, log.read_text()[-2000:]
            probe.spin(1.0)
            assert process.poll() is None, log.read_text()[-2000:]
            status = camera.status()
            assert int(status["frames_dropped"]) + int(status["bad_camera_info"]) + int(status["bad_pose"]) > 100
            camera.pose.publish(pose_msg())
            probe.spin(0.3)
            _, depth, color = camera.request()
            assert depth.encoding == "32FC1" and (depth.height, depth.width) == (224, 224)
            heights = np.frombuffer(depth.data, np.float32)
            assert np.nanmax(heights) > 0.05  # the box of the good frame stands up
        finally:
            probe.close()
