"""heightmap_node's camera pose from /tf and /tf_static over real DDS: this process is the camera and the
robot's tf publishers (world -> base static, base -> camera_link moving, camera_link -> optical static)."""

import itertools
import math

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import TransformStamped
from sensor_msgs.msg import CameraInfo, Image

from cell_contract import names
from cell_contract.geometry import yaw_to_quaternion
from cell_contract.grid import HeightmapGrid
from cell_contract.images import camera_info_from_intrinsics, image_to_numpy, numpy_to_image
from cell_contract.sim_time import to_nanoseconds, to_time_msg
from grasp_cell.bench.fuzz_messages import fuzz_transform
from heightmap_node.projection import CameraPose, Projector
from heightmap_node.synthetic import render
from heightmap_node.transform_chain import RigidTransform
from node_process import node_process
from ros_probe import RosProbe
from test_heightmap_node import BOX, INTRINSICS, POSE, STATUS, set_parameters

TFMessage = pytest.importorskip("tf2_msgs.msg", reason="`make` builds tf2_msgs").TFMessage

OPTICAL = names.CAMERA_OPTICAL_FRAME
WORLD_TO_BASE = RigidTransform((0.2, 0.1, 0.0), yaw_to_quaternion(math.pi / 2))
LINK_TO_OPTICAL = RigidTransform((0.0, 0.0, 0.0), (-0.5, 0.5, -0.5, 0.5))  # body (x forward, z up) -> optical
MAX_AGE = 0.5
GRID = HeightmapGrid()


def as_transform(pose: CameraPose) -> RigidTransform:
    return RigidTransform(pose.position, pose.quaternion)


def base_to_link_for(optical_in_world: CameraPose) -> RigidTransform:
    """The moving edge that puts the optical frame at `optical_in_world` through the static edges."""
    link_in_world = as_transform(optical_in_world).then(LINK_TO_OPTICAL.inverse())
    return WORLD_TO_BASE.inverse().then(link_in_world)


def stamped(parent: str, child: str, transform: RigidTransform, stamp_s: float) -> TransformStamped:
    msg = TransformStamped()
    msg.header.stamp, msg.header.frame_id, msg.child_frame_id = to_time_msg(stamp_s), parent, child
    t, r = msg.transform.translation, msg.transform.rotation
    t.x, t.y, t.z = transform.translation
    r.x, r.y, r.z, r.w = transform.rotation
    return msg


def shifted(dx: float) -> CameraPose:
    return CameraPose.from_arrays((POSE.position[0] + dx, POSE.position[1], POSE.position[2]), POSE.quaternion)


class Robot:
    """Camera frames plus the tf a robot publishes; collects the node's heightmaps and status."""

    def __init__(self, probe: RosProbe):
        self.probe = probe
        self.color = probe.publisher(names.COLOR_IMAGE, Image)
        self.depth = probe.publisher(names.DEPTH_IMAGE, Image)
        self.info = probe.publisher(names.COLOR_CAMERA_INFO, CameraInfo)
        self.tf = probe.node.create_publisher(TFMessage, names.TF, 100)
        self.tf_static = probe.publisher(names.TF_STATIC, TFMessage, latched=True)
        for topic, kind, latched in ((names.HEIGHTMAP_DEPTH, Image, False), (STATUS, DiagnosticArray, True)):
            probe.subscribe(topic, kind, latched=latched)
        for pub in (self.color, self.depth, self.info, self.tf, self.tf_static):
            assert probe.wait_for_subscribers(pub, 60), "heightmap_node never subscribed"
        self._stamps = itertools.count()

    def next_stamp_s(self) -> float:
        return 100.0 + 0.1 * next(self._stamps)

    def publish_static(self) -> None:
        self.tf_static.publish(TFMessage(transforms=[stamped(names.WORLD_FRAME, "base", WORLD_TO_BASE, 0.0),
                                                     stamped("camera_link", OPTICAL, LINK_TO_OPTICAL, 0.0)]))

    def move(self, optical_in_world: CameraPose, stamp_s: float) -> None:
        self.tf.publish(TFMessage(transforms=[stamped("base", "camera_link", base_to_link_for(optical_in_world), stamp_s)]))

    def frame(self, pose: CameraPose, stamp_s: float, frame_id: str = OPTICAL) -> int:
        """A frame of the box seen from `pose`, CameraInfo first; its stamp in ns."""
        color, depth = render(INTRINSICS, pose, [BOX])
        stamp = to_time_msg(stamp_s)
        self.info.publish(camera_info_from_intrinsics(INTRINSICS, stamp, OPTICAL))
        self.probe.spin(0.05)
        self.color.publish(numpy_to_image(color, "rgb8", stamp, frame_id))
        self.depth.publish(numpy_to_image(depth, "32FC1", stamp, frame_id))
        return to_nanoseconds(stamp)

    def answer(self, stamp_ns: int, timeout: float = 5.0):
        found = lambda: [m for m in self.probe.messages[names.HEIGHTMAP_DEPTH] if to_nanoseconds(m.header.stamp) == stamp_ns]  # noqa: E731
        self.probe.wait_for(lambda: bool(found()), timeout)
        return found()[0] if found() else None

    def status(self) -> dict:
        arrays = self.probe.messages[STATUS]
        return {kv.key: kv.value for kv in arrays[-1].status[0].values} if arrays else {}

    def level(self) -> int:
        return self.probe.messages[STATUS][-1].status[0].level

    def wait_dropped(self, count: int, timeout: float = 10.0) -> bool:
        return self.probe.wait_for(lambda: int(self.status().get("frames_dropped", -1)) >= count, timeout)


@pytest.fixture(scope="module")
def robot(tmp_path_factory):
    log = tmp_path_factory.mktemp("heightmap_tf") / "heightmap_node.log"
    with node_process("heightmap_node.node", params={"max_transform_age": MAX_AGE}, log_path=log) as process:
        probe = RosProbe("heightmap_tf_robot")
        try:
            yield Robot(probe), process, log
        finally:
            probe.close()


def assert_box_in_place(depth_msg, pose: CameraPose) -> None:
    """The heightmap is the one the frame's true pose gives, and the box stands where it is in world."""
    color, depth = render(INTRINSICS, pose, [BOX])
    expected = Projector(GRID).heightmaps(color, depth, INTRINSICS, pose)[1]
    heights = image_to_numpy(depth_msg)
    assert depth_msg.header.frame_id == names.WORLD_FRAME
    # The chain's composed pose differs from `pose` in the last bits only: a cell or two on an edge at most.
    differ = ~((heights == expected) | (np.isnan(heights) & np.isnan(expected)))
    assert differ.sum() <= 4, f"{differ.sum()} cells differ from the heightmap of the true pose"
    row, col = GRID.cell_of(BOX.center[0], BOX.center[1])
    assert heights[row, col] == pytest.approx(BOX.size[2] - GRID.workspace.z_min, abs=0.001)
    raised = heights > 0.01
    assert abs(raised.sum() - 30 * 20) <= 2 * (30 + 20) + 4  # 6 x 4 cm at 2 mm cells, give or take the rim


def test_a_frame_before_its_transforms_waits_for_them(robot):
    robot, process, log = robot
    stamp_s = robot.next_stamp_s()
    stamp = robot.frame(POSE, stamp_s)
    assert robot.answer(stamp, timeout=1.0) is None  # no chain yet: no heightmap
    robot.publish_static()
    robot.probe.spin(0.2)
    robot.move(POSE, stamp_s)
    depth_msg = robot.answer(stamp, timeout=10.0)
    assert depth_msg is not None, log.read_text()[-2000:]
    assert_box_in_place(depth_msg, POSE)
    assert robot.probe.wait_for(lambda: robot.level() == DiagnosticStatus.OK, 5)
    assert robot.status()["camera_pose_source"] == "tf"


def test_the_moving_edge_is_taken_at_each_frames_stamp(robot):
    robot, process, log = robot
    # The camera moves 6 cm along world x: a node that kept an older pose would put the box 30 cells off.
    for dx in (0.06, -0.04):
        stamp_s = robot.next_stamp_s()
        robot.move(shifted(dx), stamp_s)
        robot.probe.spin(0.1)
        depth_msg = robot.answer(robot.frame(shifted(dx), stamp_s))
        assert depth_msg is not None, log.read_text()[-2000:]
        assert_box_in_place(depth_msg, shifted(dx))
    # Between two samples the pose is interpolated: the frame half way is seen from half way.
    start_s = robot.next_stamp_s()
    end_s = start_s + 0.2
    robot.move(shifted(0.0), start_s)
    robot.move(shifted(0.08), end_s)
    robot.probe.spin(0.1)
    depth_msg = robot.answer(robot.frame(shifted(0.04), start_s + 0.1))
    assert depth_msg is not None, log.read_text()[-2000:]
    assert_box_in_place(depth_msg, shifted(0.04))
    for _ in range(2):
        robot.next_stamp_s()  # past end_s
    assert process.poll() is None


def test_a_missing_chain_drops_the_frame_and_says_which_frame(robot):
    robot, process, _ = robot
    stamp_s = robot.next_stamp_s()
    robot.move(POSE, stamp_s)
    robot.probe.spin(0.1)
    dropped = int(robot.status()["frames_dropped"])
    without_pose = int(robot.status()["frames_without_pose"])
    stamp = robot.frame(POSE, stamp_s, frame_id="camera_depth_optical_frame")  # nobody publishes that frame
    assert robot.wait_dropped(dropped + 1)
    status = robot.status()
    assert int(status["frames_without_pose"]) == without_pose + 1
    assert "'camera_depth_optical_frame' is not in the transforms" in status["last_drop_reason"]
    assert robot.level() == DiagnosticStatus.WARN
    assert robot.answer(stamp, timeout=0.5) is None
    assert robot.answer(robot.frame(POSE, stamp_s + 0.01)) is not None  # the good chain still serves
    assert process.poll() is None


def test_a_stale_chain_drops_frames_and_a_newer_tf_releases_the_waiting_one(robot):
    robot, process, log = robot
    last_tf_s = robot.next_stamp_s()
    robot.move(POSE, last_tf_s)
    robot.probe.spin(0.1)
    assert robot.answer(robot.frame(POSE, last_tf_s)) is not None
    dropped = int(robot.status()["frames_dropped"])
    # /tf stops; the camera, meanwhile, has moved: frames 2 s later must not be projected from the old pose.
    late = [robot.frame(shifted(0.06), last_tf_s + 2.0 + 0.1 * k) for k in range(3)]
    assert robot.wait_dropped(dropped + 2), robot.status()
    status = robot.status()
    assert "is stale" in status["last_drop_reason"] and "max_transform_age 0.5 s" in status["last_drop_reason"]
    assert "stale" in status["frame_waiting"]  # the newest frame waits for a /tf that covers it
    assert robot.level() == DiagnosticStatus.WARN
    assert all(robot.answer(stamp, timeout=0.2) is None for stamp in late)
    robot.move(shifted(0.06), late[-1] * 1e-9)  # /tf is back, with a sample at the waiting frame's stamp
    depth_msg = robot.answer(late[-1], timeout=10.0)
    assert depth_msg is not None, log.read_text()[-2000:]
    assert_box_in_place(depth_msg, shifted(0.06))
    assert all(robot.answer(stamp, timeout=0.2) is None for stamp in late[:-1])
    assert robot.probe.wait_for(lambda: robot.level() == DiagnosticStatus.OK, 5)
    for _ in range(25):
        robot.next_stamp_s()  # past the frames above
    assert process.poll() is None


def test_unusable_transforms_are_counted_and_not_kept(robot):
    robot, process, _ = robot
    before = int(robot.status()["bad_transforms"])
    stamp_s = robot.next_stamp_s()
    bad = stamped("base", "camera_link", base_to_link_for(POSE), stamp_s)
    bad.transform.rotation.w = float("nan")
    robot.tf.publish(TFMessage(transforms=[bad]))
    assert robot.probe.wait_for(lambda: int(robot.status()["bad_transforms"]) > before, 5)
    robot.move(POSE, stamp_s)
    robot.probe.spin(0.1)
    assert robot.answer(robot.frame(POSE, stamp_s)) is not None
    assert process.poll() is None


def test_fuzzed_transforms_never_kill_the_node(robot):
    robot, process, log = robot
    barrier = robot.probe.barrier("heightmap_node", log=log)
    rng = np.random.default_rng(3)
    before = int(robot.status()["bad_transforms"])
    chain = ("base", "camera_link", OPTICAL, names.WORLD_FRAME)
    for i in range(300):
        transforms = [fuzz_transform(rng, protected=chain) for _ in range(int(rng.integers(1, 4)))]
        (robot.tf_static if i % 5 == 0 else robot.tf).publish(TFMessage(transforms=transforms))
        if i % 10 == 0:
            barrier()  # paced by the node: its readers are never overrun
    barrier()
    assert process.poll() is None, log.read_text()[-2000:]
    assert robot.probe.wait_for(lambda: int(robot.status()["bad_transforms"]) > before + 100, 5), robot.status()
    robot.publish_static()  # the fuzz replaced the latched static message: the robot's comes back
    stamp_s = robot.next_stamp_s()
    robot.move(POSE, stamp_s)
    robot.probe.spin(0.2)
    depth_msg = robot.answer(robot.frame(POSE, stamp_s), timeout=10.0)
    assert depth_msg is not None, (robot.status(), log.read_text()[-2000:])
    assert_box_in_place(depth_msg, POSE)


def test_camera_frame_overrides_the_images_frame_and_world_frame_must_name_one(robot):
    robot, process, _ = robot
    (refused,) = set_parameters(robot.probe, world_frame="")
    assert not refused.successful and "world_frame" in refused.reason
    (accepted,) = set_parameters(robot.probe, camera_frame=OPTICAL)
    assert accepted.successful, accepted.reason
    try:
        stamp_s = robot.next_stamp_s()
        robot.move(POSE, stamp_s)
        robot.probe.spin(0.1)
        depth_msg = robot.answer(robot.frame(POSE, stamp_s, frame_id="driver_named_this_wrongly"))
        assert depth_msg is not None, robot.status()
        assert_box_in_place(depth_msg, POSE)
    finally:
        set_parameters(robot.probe, camera_frame="")
    assert process.poll() is None
