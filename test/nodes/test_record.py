"""grasp_cell record: a real bag of the real sim node, read back by independent readers."""

import math

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import Image

from cell_contract import names
from grasp_cell.bags.record import BagRecorder
from node_process import node_process
from ros_probe import RosProbe


def record_sim(tmp_path, storage):
    bag = tmp_path / f"bag_{storage}"
    with node_process("grasp_sim_node.node", params={"seed": 2, "camera_rate": 4.0}, log_path=tmp_path / "sim.log"):
        probe = RosProbe("bag_probe")
        probe.subscribe(names.COLOR_IMAGE, Image)
        grasp = probe.publisher(names.GRASP_COMMAND, PoseStamped)
        recorder = BagRecorder(bag, storage, domain_id=None)
        try:
            assert probe.wait_for(lambda: probe.messages[names.COLOR_IMAGE], 60)
            recorder.spin_for(2.0)
            assert probe.wait_for_subscribers(grasp)
            msg = PoseStamped()
            msg.header.frame_id = "world"
            msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = math.nan, 0.0, 0.0
            msg.pose.orientation.w = 1.0
            grasp.publish(msg)  # rejected, but recorded: commands and outcomes are in the bag
            recorder.spin_for(2.0)
            probe.spin(0.5)
        finally:
            counts = recorder.close()
            received = list(probe.messages[names.COLOR_IMAGE])
            probe.close()
    return bag, counts, received


def test_mcap_bag_reads_back_with_the_independent_mcap_reader(tmp_path):
    bag, counts, published = record_sim(tmp_path, "mcap")
    assert (bag / "metadata.yaml").is_file()
    files = list(bag.glob("*.mcap"))
    assert len(files) == 1
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    seen, images, typed = {}, [], []
    with open(files[0], "rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        for schema, channel, _message, decoded in reader.iter_decoded_messages():
            seen[channel.topic] = (schema.name, seen.get(channel.topic, (None, 0))[1] + 1)
            if channel.topic == names.absolute(names.COLOR_IMAGE):
                images.append(decoded)
            elif channel.topic == names.absolute(names.ACTION_OUTCOME):
                typed.append((schema.data.decode(), decoded))
    for topic in (names.COLOR_IMAGE, names.DEPTH_IMAGE, names.CAMERA_POSE, names.SCENE, names.OUTCOME,
                  names.ACTION_OUTCOME, names.GRASP_COMMAND, names.JOINT_STATES, names.CLOCK):
        recorded = names.absolute(topic)  # a root-namespace cell's topics
        assert recorded in seen, recorded
        assert seen[recorded][0] == names.TOPIC_TYPES[topic]
        assert seen[recorded][1] == counts[recorded]
    assert counts[names.absolute(names.COLOR_IMAGE)] >= 4
    # The typed outcome of the rejected grasp, decoded from the definition the bag carries (grasp_cell_interfaces
    # is not needed to read it), its nested types included
    assert len(typed) == 1, typed
    definition, outcome = typed[0]
    assert "string[] lifted_shapes" in definition and "MSG: geometry_msgs/PoseStamped" in definition
    assert (outcome.primitive, outcome.executed, outcome.attempt) == ("grasp", False, 0)
    assert math.isnan(outcome.command.pose.position.x) and outcome.message
    # the frames and the URDF are in the bag too, as `ros2 bag record` users expect
    assert seen["/tf"][0] == seen["/tf_static"][0] == "tf2_msgs/msg/TFMessage"
    assert seen["/robot_description"] == ("std_msgs/msg/String", 1)
    # A decoded frame equals, byte for byte, a frame the live subscriber received.
    stamps = {(m.header.stamp.sec, m.header.stamp.nanosec): m for m in published}
    match = next(i for i in images if (i.header.stamp.sec, i.header.stamp.nanosec) in stamps)
    live = stamps[(match.header.stamp.sec, match.header.stamp.nanosec)]
    assert (match.width, match.height, match.encoding) == (640, 480, "rgb8")
    assert bytes(match.data) == bytes(live.data)


def test_sqlite3_bag_reads_back_with_rosbags(tmp_path):
    bag, counts, _ = record_sim(tmp_path, "sqlite3")
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as reader:
        per_topic = {}
        for connection, _, raw in reader.messages():
            per_topic[connection.topic] = per_topic.get(connection.topic, 0) + 1
            if connection.topic == names.absolute(names.DEPTH_IMAGE):
                depth = reader.deserialize(raw, connection.msgtype)
        types = {c.topic: c.msgtype for c in reader.connections}
    depth_topic = names.absolute(names.DEPTH_IMAGE)
    assert per_topic[depth_topic] == counts[depth_topic] >= 4
    assert types[names.absolute(names.OUTCOME)] == "diagnostic_msgs/msg/DiagnosticArray"
    metres = np.frombuffer(depth.data, dtype=np.float32).reshape(depth.height, depth.width)
    assert 0.6 < np.nanmax(metres) < 0.75


def test_refuses_to_overwrite(tmp_path):
    (tmp_path / "bag").mkdir()
    with pytest.raises(FileExistsError):
        BagRecorder(tmp_path / "bag")
