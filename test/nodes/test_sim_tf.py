"""/tf, /tf_static and /robot_description of the real sim node over DDS, read the way
`ros2 topic echo` and `ros2 topic hz` would (rclpy subscribers: the pip wheels have no ros2cli)."""

import xml.etree.ElementTree as ElementTree

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from cell_contract import names
from cell_contract.geometry import quaternion_to_matrix
from cell_contract.sim_time import to_nanoseconds
from node_process import node_process
from ros_probe import RosProbe

TFMessage = pytest.importorskip("tf2_msgs.msg", reason="`make` builds tf2_msgs").TFMessage
# The type hash of tf2_msgs/msg/TFMessage on ROS 2 Jazzy (what its /tf publishers announce).
JAZZY_TFMESSAGE_HASH = "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"


def matrix(transform) -> np.ndarray:
    t, r = transform.translation, transform.rotation
    m = np.eye(4)
    m[:3, :3] = quaternion_to_matrix(r.x, r.y, r.z, r.w)
    m[:3, 3] = (t.x, t.y, t.z)
    return m


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    log = tmp_path_factory.mktemp("sim") / "sim.log"
    with node_process("grasp_sim_node.node", params={"seed": 1, "camera_rate": 5.0, "num_objects": 2}, log_path=log):
        probe = RosProbe("tf_probe")
        try:
            assert probe.wait_for(lambda: "grasp_sim_node" in probe.node.get_node_names(), 60), log.read_text()
            # Late joiners, as `ros2 topic echo` started after the node: the latched ones still arrive.
            probe.subscribe("/" + names.TF_STATIC, TFMessage, latched=True)
            probe.subscribe("/" + names.ROBOT_DESCRIPTION, String, latched=True)
            probe.subscribe(names.CAMERA_POSE, PoseStamped, latched=True)
            probe.subscribe("/" + names.TF, TFMessage, depth=100)
            probe.subscribe(names.JOINT_STATES, JointState, depth=100)
            probe.subscribe(names.CLOCK, Clock, depth=100)
            for topic in ("/" + names.TF_STATIC, "/" + names.ROBOT_DESCRIPTION, names.CAMERA_POSE):
                assert probe.wait_for_messages(topic, 1, 60), topic
            assert probe.wait_for(lambda: len(probe.messages[names.JOINT_STATES]) >= 6, 60)
            probe.spin(0.5)
            yield probe
        finally:
            probe.close()


def test_tf_static_holds_the_camera_and_the_base(sim):
    (static,) = sim.messages["/" + names.TF_STATIC]
    frames = {t.child_frame_id: t for t in static.transforms}
    chain, frame = [], names.CAMERA_OPTICAL_FRAME
    while frame != names.WORLD_FRAME:  # walk up from the optical frame to world
        chain.append(frames[frame])
        frame = frames[frame].header.frame_id
    assert [t.child_frame_id for t in reversed(chain)] == ["camera_link", "camera_color_frame", names.CAMERA_OPTICAL_FRAME]
    world_to_optical = np.linalg.multi_dot([matrix(t.transform) for t in reversed(chain)])
    pose = sim.messages[names.CAMERA_POSE][0].pose
    np.testing.assert_allclose(world_to_optical[:3, 3], (pose.position.x, pose.position.y, pose.position.z), atol=1e-9)
    o = pose.orientation
    np.testing.assert_allclose(world_to_optical[:3, :3], quaternion_to_matrix(o.x, o.y, o.z, o.w), atol=1e-9)
    assert frames["panda_link0"].header.frame_id == names.WORLD_FRAME
    assert {"camera_depth_optical_frame", "panda_hand", "panda_grasptarget"} <= set(frames)
    stamps = {to_nanoseconds(t.header.stamp) for t in static.transforms}
    assert len(stamps) == 1
    # sim time, not wall time: the stamp is one the sim's /clock has reached
    clock = [to_nanoseconds(m.clock) for m in sim.messages[names.CLOCK]]
    assert 0 < stamps.pop() <= max(clock) < 10**12


def test_tf_follows_the_joint_states_stamp_for_stamp(sim):
    joint_stamps = [to_nanoseconds(m.header.stamp) for m in sim.messages[names.JOINT_STATES]]
    tf_stamps = [to_nanoseconds(m.transforms[0].header.stamp) for m in sim.messages["/" + names.TF]]
    common = sorted(set(joint_stamps) & set(tf_stamps))
    # one /tf message per /joint_states message, same stamp: the same rate
    assert len(common) >= 5 and len(set(tf_stamps)) == len(tf_stamps)
    assert set(tf_stamps) - set(joint_stamps) <= {max(tf_stamps)}  # at most the very last in flight
    for message in sim.messages["/" + names.TF]:
        assert len({to_nanoseconds(t.header.stamp) for t in message.transforms}) == 1
    published = sim.node.get_publishers_info_by_topic("/" + names.TF)
    assert published and str(published[0].topic_type_hash) == JAZZY_TFMESSAGE_HASH


def test_robot_description_matches_joint_states_and_the_tf_tree(sim):
    robot = ElementTree.fromstring(sim.messages["/" + names.ROBOT_DESCRIPTION][0].data)
    joints = robot.findall("joint")
    movable = [j for j in joints if j.get("type") != "fixed"]
    joint_names = list(sim.messages[names.JOINT_STATES][-1].name)
    assert [j.get("name") for j in movable] == joint_names
    # Every URDF joint is on /tf (movable) or /tf_static (fixed), parent and child alike.
    edges = lambda js: {(j.find("parent").get("link"), j.find("child").get("link")) for j in js}  # noqa: E731
    tf_edges = {(t.header.frame_id, t.child_frame_id) for t in sim.messages["/" + names.TF][-1].transforms}
    static_edges = {(t.header.frame_id, t.child_frame_id) for t in sim.messages["/" + names.TF_STATIC][0].transforms}
    assert tf_edges == edges(movable)
    assert static_edges == edges([j for j in joints if j.get("type") == "fixed"])
    assert {names.WORLD_FRAME, names.CAMERA_OPTICAL_FRAME} <= {link.get("name") for link in robot.findall("link")}


def test_a_namespaced_cell_namespaces_its_tf_topics(tmp_path):
    with node_process("grasp_sim_node.node", "--ros-args", "-r", "__ns:=/cell_3", log_path=tmp_path / "sim.log"):
        probe = RosProbe("ns_probe")
        try:
            probe.subscribe("/cell_3/" + names.TF_STATIC, TFMessage, latched=True)
            probe.subscribe("/cell_3/" + names.ROBOT_DESCRIPTION, String, latched=True)
            probe.subscribe("/cell_3/" + names.TF, TFMessage)
            for topic in ("/cell_3/" + names.TF_STATIC, "/cell_3/" + names.ROBOT_DESCRIPTION, "/cell_3/" + names.TF):
                assert probe.wait_for_messages(topic, 1, 60), (topic, (tmp_path / "sim.log").read_text()[-2000:])
            published = {name for name, _ in probe.node.get_publisher_names_and_types_by_node("grasp_sim_node", "/cell_3")}
            assert {"/cell_3/" + names.TF, "/cell_3/" + names.TF_STATIC, "/cell_3/" + names.ROBOT_DESCRIPTION} <= published
            assert not {"/" + names.TF, "/" + names.TF_STATIC, "/" + names.ROBOT_DESCRIPTION} & published
        finally:
            probe.close()


def test_without_tf2_msgs_the_cell_runs_and_says_why_there_is_no_tf(tmp_path, monkeypatch):
    """A pip install whose tf2_msgs build failed: everything else is published, and a warning says so."""
    shadow = tmp_path / "shadow" / "tf2_msgs"
    shadow.mkdir(parents=True)
    (shadow / "__init__.py").write_text('raise ImportError("tf2_msgs hidden by the test")\n')
    monkeypatch.setenv("PYTHONPATH", str(tmp_path / "shadow"))
    log = tmp_path / "sim.log"
    with node_process("grasp_sim_node.node", "--ros-args", "-r", "__ns:=/no_tf", log_path=log):
        probe = RosProbe("no_tf_probe")
        try:
            probe.subscribe("/no_tf/" + names.ROBOT_DESCRIPTION, String, latched=True)
            assert probe.wait_for_messages("/no_tf/" + names.ROBOT_DESCRIPTION, 1, 60), log.read_text()[-2000:]
            probe.spin(1.0)
            published = {name for name, _ in probe.node.get_publisher_names_and_types_by_node("grasp_sim_node", "/no_tf")}
        finally:
            probe.close()
    assert names.absolute(names.JOINT_STATES, "/no_tf") in published and names.absolute(names.COLOR_IMAGE, "/no_tf") in published
    assert not {"/no_tf/" + names.TF, "/no_tf/" + names.TF_STATIC} & published
    assert "tf2_msgs is not importable: /tf and /tf_static are not published" in log.read_text()
