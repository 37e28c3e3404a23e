"""heightmap_node over real DDS: the node runs as a subprocess, this process is the camera."""

import itertools

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import MapMetaData
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo, Image, PointCloud2

from cell_contract import names
from cell_contract.grid import HeightmapGrid, Workspace
from cell_contract.images import camera_info_from_intrinsics, image_to_numpy, numpy_to_image, pointcloud2_to_xyzrgb
from cell_contract.sim_time import to_nanoseconds, to_time_msg
from grasp_cell.bench.fuzz_messages import fuzz_camera_info, fuzz_image, fuzz_pose
from heightmap_node.projection import CameraPose, Projector
from heightmap_node.synthetic import Box, Intrinsics, render
from node_process import node_process
from ros_probe import RosProbe

STATUS = "/heightmap_node/status"
TOPIC_POSE = {"camera_pose_source": "topic"}  # these tests play a camera that publishes /camera/pose
INTRINSICS = Intrinsics(320, 240, 280.0, 280.0, 159.5, 119.5)
POSE = CameraPose.from_arrays((0.5, 0.0, 0.5), (1.0, 0.0, 0.0, 0.0))  # straight down
BOX = Box(center=(0.55, 0.04, 0.03), size=(0.06, 0.04, 0.06), color=(10, 200, 30))
COLOR, DEPTH = render(INTRINSICS, POSE, [BOX])


def pose_msg(pose: CameraPose = POSE, frame_id: str = names.WORLD_FRAME) -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = frame_id
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = pose.position
    q = msg.pose.orientation
    q.x, q.y, q.z, q.w = pose.quaternion
    return msg


class Camera:
    """The test side: publishes frames like grasp_sim_node, collects what the node answers."""

    def __init__(self, probe: RosProbe):
        self.probe = probe
        self.color = probe.publisher(names.COLOR_IMAGE, Image)
        self.depth = probe.publisher(names.DEPTH_IMAGE, Image)
        self.info = probe.publisher(names.COLOR_CAMERA_INFO, CameraInfo)
        self.pose = probe.publisher(names.CAMERA_POSE, PoseStamped, latched=True)
        for topic, kind, latched in ((names.HEIGHTMAP_DEPTH, Image, False), (names.HEIGHTMAP_COLOR, Image, False),
                                     (names.HEIGHTMAP_METADATA, MapMetaData, True), (STATUS, DiagnosticArray, True)):
            probe.subscribe(topic, kind, latched=latched)
        self._stamps = itertools.count()
        for pub in (self.color, self.depth, self.info, self.pose):
            assert probe.wait_for_subscribers(pub, 60), "heightmap_node never subscribed"
        assert probe.wait_for(lambda: probe.node.count_publishers(names.HEIGHTMAP_DEPTH) > 0, 30)

    def next_stamp(self):
        return to_time_msg(100.0 + 0.1 * next(self._stamps))

    def publish(self, color_msg=None, depth_msg=None, info=True):
        """One frame (good images unless given), CameraInfo first; returns the stamp in ns."""
        stamp = self.next_stamp()
        color_msg = color_msg or numpy_to_image(COLOR, "rgb8", frame_id=names.CAMERA_OPTICAL_FRAME)
        depth_msg = depth_msg or numpy_to_image(DEPTH, "32FC1", frame_id=names.CAMERA_OPTICAL_FRAME)
        if info:
            self.info.publish(camera_info_from_intrinsics(INTRINSICS, stamp, names.CAMERA_OPTICAL_FRAME))
            self.probe.spin(0.05)  # topics are not ordered against each other
        for msg in (color_msg, depth_msg):
            msg.header.stamp = stamp
        self.color.publish(color_msg)
        self.depth.publish(depth_msg)
        return to_nanoseconds(stamp)

    def answer(self, stamp_ns, topic=names.HEIGHTMAP_DEPTH, timeout=5.0):
        found = lambda: [m for m in self.probe.messages[topic] if to_nanoseconds(m.header.stamp) == stamp_ns]  # noqa: E731
        self.probe.wait_for(lambda: bool(found()), timeout)
        return found()[0] if found() else None

    def request(self, attempts=4, **kwargs):
        """A good frame until the node answers it (the first may race CameraInfo or pose)."""
        for _ in range(attempts):
            stamp = self.publish(**kwargs)
            depth = self.answer(stamp)
            if depth is not None:
                return stamp, depth, self.answer(stamp, names.HEIGHTMAP_COLOR)
        raise AssertionError("heightmap_node answered no frame")

    def status(self) -> dict:
        arrays = self.probe.messages[STATUS]
        return {kv.key: kv.value for kv in arrays[-1].status[0].values} if arrays else {}

    def wait_dropped(self, count, timeout=10.0) -> bool:
        return self.probe.wait_for(lambda: int(self.status().get("frames_dropped", -1)) >= count, timeout)


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    log = tmp_path_factory.mktemp("heightmap") / "heightmap_node.log"
    with node_process("heightmap_node.node", params=TOPIC_POSE, log_path=log) as process:
        probe = RosProbe("heightmap_test_camera")
        try:
            camera = Camera(probe)
            camera.pose.publish(pose_msg())
            yield camera, process, log
        finally:
            probe.close()


def test_a_frame_in_gives_heightmaps_out_with_its_stamp(cell):
    camera, process, _ = cell
    metadata = camera.probe.wait_for_messages(names.HEIGHTMAP_METADATA)[-1]
    grid = HeightmapGrid()
    assert (metadata.width, metadata.height) == (grid.width, grid.height) == (224, 224)
    assert metadata.resolution == pytest.approx(grid.resolution)
    origin = metadata.origin.position
    assert (origin.x, origin.y, origin.z) == pytest.approx((grid.workspace.x_min, grid.workspace.y_min, grid.workspace.z_min))

    stamp, depth_msg, color_msg = camera.request()
    for msg, encoding in ((depth_msg, "32FC1"), (color_msg, "rgb8")):
        assert to_nanoseconds(msg.header.stamp) == stamp
        assert msg.header.frame_id == names.WORLD_FRAME and msg.encoding == encoding
    expected_color, expected_depth = Projector(grid).heightmaps(COLOR, DEPTH, INTRINSICS, POSE)
    heights, colors = image_to_numpy(depth_msg), image_to_numpy(color_msg)
    assert np.array_equal(heights.view(np.uint32), expected_depth.view(np.uint32))
    assert np.array_equal(colors, expected_color)
    row, col = grid.cell_of(BOX.center[0], BOX.center[1])
    assert heights[row, col] == pytest.approx(BOX.size[2] - grid.workspace.z_min, abs=0.001)
    assert tuple(colors[row, col]) == BOX.color
    raised = heights > 0.01
    assert abs(raised.sum() - (30 * 20)) <= 2 * (30 + 20) + 4  # 6 x 4 cm at 2 mm cells, give or take the rim
    assert process.poll() is None


def test_point_cloud_while_subscribed(cell):
    camera, _, _ = cell
    camera.probe.subscribe(names.POINT_CLOUD, PointCloud2)
    assert camera.probe.wait_for(lambda: camera.probe.node.count_subscribers(names.POINT_CLOUD) > 0, 10)
    camera.probe.spin(0.5)  # the node must see the subscription before the frame
    stamp, _, _ = camera.request()
    cloud = camera.answer(stamp, names.POINT_CLOUD)
    assert cloud is not None and cloud.header.frame_id == names.WORLD_FRAME
    xyz, rgb = pointcloud2_to_xyzrgb(cloud)
    expected_xyz, expected_rgb = Projector().points(COLOR, DEPTH, INTRINSICS, POSE)
    assert np.array_equal(xyz, expected_xyz) and np.array_equal(rgb, expected_rgb)
    assert np.all(np.abs(xyz[:, 2]) < 0.061)  # table and box top, nothing else


def test_malformed_frames_are_dropped_and_the_node_keeps_serving(cell):
    camera, process, log = cell
    camera.request()
    dropped = int(camera.status()["frames_dropped"]) if camera.status() else 0

    wrong_encoding = numpy_to_image(COLOR, "rgb8")
    wrong_encoding.encoding = "yuv422"
    small_color = numpy_to_image(COLOR[::2, ::2].copy(), "rgb8")
    short_depth = numpy_to_image(DEPTH, "32FC1")
    short_depth.data = bytes(short_depth.data)[:1000]
    unknown_depth = numpy_to_image(DEPTH, "32FC1")
    unknown_depth.encoding = "64FC1"
    for bad in ({"color_msg": wrong_encoding}, {"color_msg": small_color}, {"depth_msg": short_depth},
                {"depth_msg": unknown_depth}):
        camera.publish(**bad)
        dropped += 1
        assert camera.wait_dropped(dropped), f"{bad} was not dropped: {camera.status()}"

    camera.info.publish(CameraInfo())  # all zeros
    camera.probe.spin(0.3)
    camera.publish(info=False)
    dropped += 1
    assert camera.wait_dropped(dropped)
    assert "camera_info" in camera.status()["last_drop_reason"]

    camera.pose.publish(pose_msg(CameraPose((0.5, float("nan"), 0.5), POSE.quaternion)))
    camera.probe.spin(0.3)
    camera.publish()
    dropped += 1
    assert camera.wait_dropped(dropped)
    assert "pose" in camera.status()["last_drop_reason"]

    camera.pose.publish(pose_msg())
    camera.probe.spin(0.3)
    stamp, depth_msg, _ = camera.request()
    assert depth_msg.width == 224 and process.poll() is None, log.read_text()[-2000:]
    status = camera.status()
    assert int(status["bad_camera_info"]) >= 1 and int(status["bad_pose"]) >= 1


def test_a_bad_camera_info_or_pose_shows_on_the_status_without_a_frame(cell):
    camera, process, log = cell
    camera.request()
    before = camera.status()
    camera.info.publish(CameraInfo())  # all zeros; no frame follows
    assert camera.probe.wait_for(lambda: int(camera.status()["bad_camera_info"]) > int(before["bad_camera_info"]), 5)
    assert camera.probe.messages[STATUS][-1].status[0].level == DiagnosticStatus.WARN
    camera.pose.publish(pose_msg(CameraPose((0.5, float("nan"), 0.5), POSE.quaternion)))
    assert camera.probe.wait_for(lambda: int(camera.status()["bad_pose"]) > int(before["bad_pose"]), 5)
    camera.pose.publish(pose_msg())
    camera.info.publish(camera_info_from_intrinsics(INTRINSICS, camera.next_stamp(), names.CAMERA_OPTICAL_FRAME))
    assert camera.probe.wait_for(lambda: camera.probe.messages[STATUS][-1].status[0].level == DiagnosticStatus.OK, 5)
    camera.request()
    assert process.poll() is None


def test_fuzzed_inputs_never_kill_the_node(cell):
    camera, process, log = cell
    rng = np.random.default_rng(5)
    for i in range(60):
        camera.color.publish(fuzz_image(rng))
        camera.depth.publish(fuzz_image(rng))
        if i % 3 == 0:
            camera.info.publish(fuzz_camera_info(rng))
        if i % 6 == 0:
            camera.pose.publish(fuzz_pose(rng))
        camera.probe.spin(0.01)
    camera.probe.spin(1.0)
    assert process.poll() is None, log.read_text()[-2000:]
    camera.pose.publish(pose_msg())
    camera.probe.spin(0.3)
    camera.request()


def set_parameters(probe, **values):
    client = probe.node.create_client(SetParameters, "/heightmap_node/set_parameters")
    assert client.wait_for_service(timeout_sec=10)
    request = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
    future = client.call_async(request)
    assert probe.wait_for(future.done, 10)
    probe.node.destroy_client(client)
    return future.result().results


def test_runtime_parameters_rebuild_the_grid_or_are_rejected_with_a_reason(cell):
    camera, _, _ = cell
    probe = camera.probe
    metadata_count = len(probe.messages[names.HEIGHTMAP_METADATA])
    (result,) = set_parameters(probe, resolution=0.004)
    assert result.successful, result.reason
    assert probe.wait_for(lambda: len(probe.messages[names.HEIGHTMAP_METADATA]) > metadata_count, 10)
    metadata = probe.messages[names.HEIGHTMAP_METADATA][-1]
    assert (metadata.width, metadata.height) == (112, 112) and metadata.resolution == pytest.approx(0.004)
    _, depth_msg, color_msg = camera.request()
    assert (depth_msg.width, depth_msg.height, color_msg.width) == (112, 112, 112)

    (result,) = set_parameters(probe, workspace_x_min=0.8)  # above x_max
    assert not result.successful and "min < max" in result.reason
    (result,) = set_parameters(probe, workspace_z_max=50.0)  # outside the descriptor's range
    assert not result.successful
    results = set_parameters(probe, resolution=0.002, workspace_x_min=0.276)
    assert all(r.successful for r in results)
    _, depth_msg, _ = camera.request()
    assert depth_msg.width == 224

    (result,) = set_parameters(probe, workspace_x_max=0.5)
    assert result.successful, result.reason
    _, depth_msg, _ = camera.request()
    assert (depth_msg.width, depth_msg.height) == (112, 224)
    metadata = probe.messages[names.HEIGHTMAP_METADATA][-1]
    assert (metadata.width, metadata.height) == (112, 224)
    expected = Projector(HeightmapGrid(Workspace(x_max=0.5))).heightmaps(COLOR, DEPTH, INTRINSICS, POSE)[1]
    assert np.array_equal(image_to_numpy(depth_msg).view(np.uint32), expected.view(np.uint32))
    (result,) = set_parameters(probe, workspace_x_max=0.724)
    assert result.successful
