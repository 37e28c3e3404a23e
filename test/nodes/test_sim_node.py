"""grasp_sim_node as a real subprocess over real DDS, checked like a user would."""

import math

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from grasp_cell_interfaces.msg import ActionOutcome
from visualization_msgs.msg import MarkerArray

from cell_contract import names
from cell_contract.images import image_to_numpy, intrinsics_from_camera_info
from cell_contract.outcome import from_action_outcome, from_status
from cell_contract.sim_time import to_nanoseconds, to_time_msg
from node_process import node_process
from ros_probe import RosProbe

TOPICS = {
    names.CLOCK: (Clock, False), names.COLOR_IMAGE: (Image, False), names.DEPTH_IMAGE: (Image, False),
    names.COLOR_CAMERA_INFO: (CameraInfo, False), names.DEPTH_CAMERA_INFO: (CameraInfo, False),
    names.CAMERA_POSE: (PoseStamped, True), names.JOINT_STATES: (JointState, False),
    names.SCENE: (MarkerArray, True), names.OUTCOME: (DiagnosticArray, False), names.TARGET_SHAPE: (String, True),
}


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    log = tmp_path_factory.mktemp("sim") / "grasp_sim_node.log"
    with node_process("grasp_sim_node.node", params={"seed": 5, "camera_rate": 2.0}, log_path=log) as process:
        probe = RosProbe()
        for topic, (msg_type, latched) in TOPICS.items():
            probe.subscribe(topic, msg_type, latched)
        probe.subscribe(names.ACTION_OUTCOME, ActionOutcome)
        probe.grasp = probe.publisher(names.GRASP_COMMAND, PoseStamped)
        probe.push = probe.publisher(names.PUSH_COMMAND, PoseStamped)
        assert probe.wait_for(lambda: all(probe.messages[t] for t in TOPICS if t != names.OUTCOME), 60), (
            f"topics missing: {[t for t in TOPICS if not probe.messages[t]]}; log: {log.read_text()[-2000:]}")
        assert probe.wait_for_subscribers(probe.grasp) and probe.wait_for_subscribers(probe.push)
        probe.process = process
        yield probe
        probe.close()
        assert process.poll() is None, f"node died: {log.read_text()[-2000:]}"


def command(x, y, z, yaw, frame="world"):
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = x, y, z
    msg.pose.orientation.z, msg.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    return msg


def next_outcome(probe, timeout=30.0):
    before = len(probe.messages[names.OUTCOME])
    assert probe.wait_for(lambda: len(probe.messages[names.OUTCOME]) > before, timeout), "no outcome"
    return probe.messages[names.OUTCOME][before]


def test_every_topic_has_the_contract_types_and_sizes(sim):
    color = sim.messages[names.COLOR_IMAGE][-1]
    depth = sim.messages[names.DEPTH_IMAGE][-1]
    info = sim.messages[names.COLOR_CAMERA_INFO][-1]
    assert (color.encoding, color.width, color.height) == ("rgb8", 640, 480)
    assert (depth.encoding, depth.width, depth.height) == ("32FC1", 640, 480)
    assert color.header.frame_id == depth.header.frame_id == names.CAMERA_OPTICAL_FRAME
    assert (info.width, info.height) == (640, 480)
    intr = intrinsics_from_camera_info(info)
    assert abs(intr.cx - 319.5) < 1e-6 and abs(intr.cy - 239.5) < 1e-6 and intr.fx > 0
    assert list(info.k) == list(sim.messages[names.DEPTH_CAMERA_INFO][-1].k)
    metres = image_to_numpy(depth)
    assert 0.6 < np.nanmax(metres) < 0.75  # the table is 0.7 m below the camera
    assert image_to_numpy(color).shape == (480, 640, 3)
    joints = sim.messages[names.JOINT_STATES][-1]
    assert len(joints.name) == 9 and "panda_finger_joint1" in joints.name
    pose = sim.messages[names.CAMERA_POSE][-1]
    assert pose.header.frame_id == names.WORLD_FRAME and abs(pose.pose.position.z - 0.7) < 1e-6
    markers = [m for m in sim.messages[names.SCENE][-1].markers if m.ns]
    assert len(markers) == 8 and all(m.text and m.header.frame_id == "world" for m in markers)
    assert [m.data for m in sim.messages[names.TARGET_SHAPE]] == [""]  # untargeted, published once
    clocks = [to_nanoseconds(c.clock) for c in sim.messages[names.CLOCK]]
    assert clocks == sorted(clocks) and clocks[-1] > 0


def test_grasp_at_a_marker_gets_an_outcome_and_a_fresh_frame(sim):
    markers = [m for m in sim.messages[names.SCENE][-1].markers if m.ns in ("cube", "cylinder")]
    target = markers[0] if markers else [m for m in sim.messages[names.SCENE][-1].markers if m.ns][0]
    frames_before = len(sim.messages[names.DEPTH_IMAGE])
    typed_before = len(sim.messages[names.ACTION_OUTCOME])
    grasp = command(target.pose.position.x, target.pose.position.y, target.pose.position.z + target.scale.z / 2, 0.0)
    grasp.header.stamp = to_time_msg(0.25)  # the state it was chosen on
    sim.grasp.publish(grasp)
    array = next_outcome(sim)
    status = array.status[0]
    assert status.name == "grasp" and status.level == DiagnosticStatus.OK
    outcome = from_status(status)
    assert outcome.attempt == 1 and outcome.objects_remaining in (6, 7, 8)
    stamp = to_nanoseconds(array.header.stamp)
    # the same outcome typed, with the command's stamp
    assert sim.wait_for(lambda: len(sim.messages[names.ACTION_OUTCOME]) > typed_before, 20), "no typed outcome"
    typed, command_stamp = from_action_outcome(sim.messages[names.ACTION_OUTCOME][typed_before])
    assert command_stamp == 250_000_000 and typed.stamp_ns == stamp
    assert typed.to_values() == outcome.to_values() and typed.executed and typed.message == status.message
    assert sim.wait_for(lambda: any(to_nanoseconds(f.header.stamp) >= stamp
                                    for f in sim.messages[names.DEPTH_IMAGE][frames_before:]), 20)


@pytest.mark.parametrize("bad, reason", [
    (command(math.nan, 0.0, 0.0, 0.0), "non-finite"),
    (command(1.5, 0.0, 0.0, 0.0), "outside workspace"),
    (command(0.5, 0.0, 0.0, 0.0, frame="camera_color_optical_frame"), "frame_id"),
])
def test_malformed_commands_get_warn_outcomes_and_the_node_keeps_running(sim, bad, reason):
    sim.grasp.publish(bad)
    status = next_outcome(sim).status[0]
    assert status.level == DiagnosticStatus.WARN and reason in status.message
    assert sim.process.poll() is None


def test_unnormalised_quaternion_push_is_rejected(sim):
    bad = command(0.5, 0.0, 0.0, 0.0)
    bad.pose.orientation.w = 3.0
    sim.push.publish(bad)
    status = next_outcome(sim).status[0]
    assert status.name == "push" and status.level == DiagnosticStatus.WARN and "norm" in status.message


def test_reset_service_makes_a_new_scene(sim):
    client = sim.node.create_client(Trigger, names.RESET_SCENE_SERVICE)
    assert client.wait_for_service(timeout_sec=20)
    future = client.call_async(Trigger.Request())
    assert sim.wait_for(future.done, 30)
    assert future.result().success
    markers = sim.messages[names.SCENE]
    assert sim.wait_for(lambda: len([m for m in markers[-1].markers if m.ns]) == 8, 10)


def test_command_while_busy_is_rejected_not_queued(sim):
    before = len(sim.messages[names.OUTCOME])
    sim.grasp.publish(command(0.5, 0.0, 0.02, 0.0))
    sim.grasp.publish(command(0.5, 0.05, 0.02, 0.0))
    assert sim.wait_for(lambda: len(sim.messages[names.OUTCOME]) >= before + 2, 30)
    statuses = [a.status[0] for a in sim.messages[names.OUTCOME][before:before + 2]]
    levels = sorted(s.level for s in statuses)
    assert levels == [DiagnosticStatus.OK, DiagnosticStatus.WARN]
    assert any("busy" in s.message for s in statuses)
