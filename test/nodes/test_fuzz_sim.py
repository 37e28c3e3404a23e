"""Malformed commands never kill grasp_sim_node: 1000 per command topic, then a normal grasp."""

import math

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped

from cell_contract import names
from grasp_cell.bench.fuzz_messages import fuzz_pose
from node_process import node_process
from ros_probe import RosProbe

MESSAGES_PER_TOPIC = 1000
BATCH = 10


def test_fuzzed_commands_are_answered_and_the_node_survives(tmp_path):
    log = tmp_path / "sim.log"
    with node_process("grasp_sim_node.node", params={"seed": 1, "camera_rate": 0.0}, log_path=log) as process:
        probe = RosProbe("fuzz_probe")
        probe.subscribe(names.OUTCOME, DiagnosticArray, depth=2000)
        publishers = {topic: probe.publisher(topic, PoseStamped) for topic in (names.GRASP_COMMAND, names.PUSH_COMMAND)}
        for pub in publishers.values():
            assert probe.wait_for_subscribers(pub, 60)
        rng = np.random.default_rng(0)
        sent = 0
        for pub in publishers.values():
            for _ in range(MESSAGES_PER_TOPIC // BATCH):
                for _ in range(BATCH):  # batches within the queue depth: DDS keeps every one
                    pub.publish(fuzz_pose(rng))
                sent += BATCH
                assert probe.wait_for(lambda expected=sent: len(probe.messages[names.OUTCOME]) >= expected, 30), (
                    f"{len(probe.messages[names.OUTCOME])} outcomes for {sent} commands; {log.read_text()[-1500:]}")
        statuses = [a.status[0] for a in probe.messages[names.OUTCOME]]
        assert all(s.level in (DiagnosticStatus.OK, DiagnosticStatus.WARN) for s in statuses)
        assert all(s.message for s in statuses if s.level == DiagnosticStatus.WARN)
        assert process.poll() is None, log.read_text()[-2000:]

        probe.spin(2.0)  # let a last executed primitive finish
        before = len(probe.messages[names.OUTCOME])
        good = PoseStamped()
        good.header.frame_id = "world"
        good.pose.position.x, good.pose.position.y, good.pose.position.z = 0.5, 0.0, 0.03
        good.pose.orientation.z, good.pose.orientation.w = math.sin(0.2), math.cos(0.2)
        publishers[names.GRASP_COMMAND].publish(good)
        assert probe.wait_for(lambda: len(probe.messages[names.OUTCOME]) > before, 30)
        answer = probe.messages[names.OUTCOME][before].status[0]
        assert answer.level == DiagnosticStatus.OK and answer.name == "grasp", answer.message
        probe.close()
