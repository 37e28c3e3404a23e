"""heightmap_node: registered RGB-D frames -> colour/depth heightmaps and a world point cloud.

Subscribes the camera (colour, depth, colour CameraInfo) and its pose (the chain `world_frame` ->
camera in /tf and /tf_static at each frame's stamp, or the latched /camera/pose), pairs colour and
depth by exact stamp, and publishes /heightmap/{color,depth} with the frame's stamp,
/heightmap/metadata (latched) and, only while someone listens, /camera/points. The science is in
projection.py and transform_chain.py; this file only translates messages. See msgs_doc/heightmap_node.md.
"""

from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import MapMetaData
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, PointCloud2

try:
    from tf2_msgs.msg import TFMessage
except ImportError:  # a pip install builds tf2_msgs at `make` (interfaces/build_interfaces.py)
    TFMessage = None

from cell_contract import names
from cell_contract.grid import HeightmapGrid
from cell_contract.liveliness import offer_liveliness
from cell_contract.images import numpy_to_image, xyzrgb_to_pointcloud2
from cell_contract.node_main import run_node
from cell_contract.messages import grid_to_metadata
from cell_contract.pairing import StampPairer
from cell_contract.params import WORKSPACE_PARAMETERS, check_choice, declare, declare_workspace, workspace_from
from cell_contract.qos import latched_qos, stream_qos
from cell_contract.sim_time import to_nanoseconds

from .frames import decode_frame, decode_intrinsics, decode_pose
from .projection import CameraPose, FrameError, Projector
from .transform_chain import MISSING, STALE, TransformBuffer, TransformError, checked_transform

GRID_PARAMS = WORKSPACE_PARAMETERS + ("resolution",)
MAX_CELLS_PER_SIDE = 4096
STATUS_TOPIC = "~/status"
DROP_PREFIX = "dropped frame: "
NO_CAMERA_INFO = "no camera_info received yet"
NO_POSE = "no camera pose received yet"
NO_FRAME_POSED = "no frame has had a camera pose from /tf yet"
POSE_SOURCES = ("tf", "topic")
TF_QUEUE_DEPTH = 100  # tf2_ros' listener depth


def grid_from(values: dict) -> HeightmapGrid:
    """The grid the parameters describe; ValueError with a reason when they do not make one."""
    grid = HeightmapGrid(workspace_from(values), float(values["resolution"]))
    if not (1 <= grid.width <= MAX_CELLS_PER_SIDE and 1 <= grid.height <= MAX_CELLS_PER_SIDE):
        raise ValueError(f"grid would be {grid.width}x{grid.height} cells; each side must be 1..{MAX_CELLS_PER_SIDE}")
    return grid


class HeightmapNode(Node):
    def __init__(self):
        super().__init__("heightmap_node")
        default = HeightmapGrid()
        declare_workspace(self, "points kept in [min, max) on each axis", read_only=False)
        declare(self, "resolution", default.resolution, "heightmap cell size, metres", low=0.0005, high=0.1)
        self._queue_size = declare(self, "queue_size", 10, "unpaired colour/depth images kept while waiting for "
                                   "the other image of the same stamp", low=1, high=100, read_only=True)
        self._cloud_workspace_only = declare(
            self, "cloud_workspace_only", False,
            "publish only the points inside the workspace on /camera/points (default: every valid pixel)")
        self._warn_period = declare(self, "warn_period", 5.0, "seconds between repeated warnings about bad "
                                    "frames (each one is still counted on ~/status)", low=0.1, high=3600.0)
        self._pose_source = declare(self, "camera_pose_source", "tf", "where the camera pose comes from: tf (the "
                                    "chain world_frame -> camera_frame on /tf and /tf_static at each frame's stamp) "
                                    "or topic (the latched /camera/pose)", choices=POSE_SOURCES, read_only=True)
        self._world_frame = declare(self, "world_frame", names.WORLD_FRAME, "the frame the workspace, the heightmaps "
                                    "and the point cloud are in")
        self._camera_frame = declare(self, "camera_frame", "", "the optical frame (z forward, x right, y down) of "
                                     "the registered depth image ('' = the depth image's header.frame_id)")
        self._max_transform_age = declare(self, "max_transform_age", 0.5, "seconds a moving transform's nearest "
                                          "sample may be from a frame's stamp; farther, the frame waits for a newer "
                                          "/tf or is dropped", low=0.0, high=3600.0)
        if check_choice("camera_pose_source", self._pose_source, POSE_SOURCES):
            raise ValueError(check_choice("camera_pose_source", self._pose_source, POSE_SOURCES))
        if self._pose_source == "tf" and TFMessage is None:
            self.get_logger().error("tf2_msgs is not importable: the camera pose comes from /camera/pose instead of "
                                    "/tf (pip installs: run `.venv/bin/python interfaces/build_interfaces.py`)")
            self._pose_source = "topic"
        self._projector = Projector(grid_from({n: self.get_parameter(n).value for n in GRID_PARAMS}))
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        self._pairs: StampPairer[Image] = StampPairer(self._queue_size, on_unpaired=self._unpaired)
        self._intrinsics, self._intrinsics_error = None, NO_CAMERA_INFO
        self._pose, self._pose_error = None, NO_POSE if self._pose_source == "topic" else NO_FRAME_POSED
        self._transforms = TransformBuffer()
        self._had_pose = False  # a frame got a pose once: from then on a missing chain drops frames
        # One frame whose camera_info or pose is not there yet: (colour, depth, why it waits).
        self._waiting: tuple[Image, Image, str] | None = None
        self._counts = {"frames_processed": 0, "frames_dropped": 0, "frames_unpaired": 0,
                        "bad_camera_info": 0, "bad_pose": 0, "bad_transforms": 0, "frames_without_pose": 0}
        self._last_drop = ""
        self._warned: dict[str, tuple[float, int]] = {}
        self._last_processing_ms = float("nan")
        self._status_dirty = True

        self._color_pub = self.create_publisher(Image, names.HEIGHTMAP_COLOR, stream_qos())
        self._depth_pub = self.create_publisher(Image, names.HEIGHTMAP_DEPTH, stream_qos())
        self._metadata_pub = self.create_publisher(MapMetaData, names.HEIGHTMAP_METADATA, latched_qos())
        self._cloud_pub = self.create_publisher(PointCloud2, names.POINT_CLOUD, stream_qos())
        # with a liveliness lease: a policy tells this node stopped from this node slow by it
        self._status_pub = self.create_publisher(DiagnosticArray, STATUS_TOPIC, offer_liveliness(latched_qos()))

        # the names after remapping (the RealSense layout's, say), for the start-up line
        self._camera_topics = tuple(self.create_subscription(Image, topic, callback, stream_qos()).topic_name
                                    for topic, callback in ((names.COLOR_IMAGE, self._on_color),
                                                            (names.DEPTH_IMAGE, self._on_depth)))
        self.create_subscription(CameraInfo, names.COLOR_CAMERA_INFO, self._on_camera_info, stream_qos())
        if self._pose_source == "topic":
            self.create_subscription(PoseStamped, names.CAMERA_POSE, self._on_pose, latched_qos())
        else:
            self.create_subscription(TFMessage, names.TF, lambda m: self._on_tf(m, False), stream_qos(TF_QUEUE_DEPTH))
            self.create_subscription(TFMessage, names.TF_STATIC, lambda m: self._on_tf(m, True), latched_qos())
        self.create_timer(1.0, self._publish_status_if_changed)

        self._publish_metadata()
        self._publish_status()
        grid = self._projector.grid
        self.get_logger().info(f"heightmaps {grid.width}x{grid.height} at {grid.resolution} m, workspace {grid.workspace}"
                               f", camera from {' and '.join(self._camera_topics)}, its pose from {self._pose_source}")

    # --- parameters: validate the whole new set first, then rebuild the grid -----------------
    def _check_parameters(self, parameters) -> SetParametersResult:
        values = {name: self.get_parameter(name).value for name in GRID_PARAMS}
        values.update({p.name: p.value for p in parameters if p.name in GRID_PARAMS})
        for p in parameters:
            if p.name == "world_frame" and not str(p.value).strip():
                return SetParametersResult(successful=False, reason="world_frame must name a frame")
        try:
            grid_from(values)
        except (ValueError, TypeError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters) -> None:
        for p in parameters:
            if p.name == "cloud_workspace_only":
                self._cloud_workspace_only = bool(p.value)
            elif p.name == "warn_period":
                self._warn_period = float(p.value)
            elif p.name == "world_frame":
                self._world_frame = str(p.value)
            elif p.name == "camera_frame":
                self._camera_frame = str(p.value)
            elif p.name == "max_transform_age":
                self._max_transform_age = float(p.value)
        if any(p.name in GRID_PARAMS for p in parameters):
            grid = grid_from({n: self.get_parameter(n).value for n in GRID_PARAMS})
            self._projector = Projector(grid)
            self._publish_metadata()
            self.get_logger().info(f"grid now {grid.width}x{grid.height} at {grid.resolution} m, {grid.workspace}")

    # --- inputs --------------------------------------------------------------------------------
    def _on_camera_info(self, msg: CameraInfo) -> None:
        before = self._intrinsics_error
        try:
            self._intrinsics, self._intrinsics_error = decode_intrinsics(msg), ""
        except FrameError as error:
            self._intrinsics, self._intrinsics_error = None, str(error)
            self._counts["bad_camera_info"] += 1
            self._warn(str(error))
        # a count went up or the level changed: the latched status says so without waiting for a frame
        self._status_dirty |= bool(self._intrinsics_error) or self._intrinsics_error != before
        self._retry_waiting()

    def _on_pose(self, msg: PoseStamped) -> None:
        before = self._pose_error
        try:
            self._pose, self._pose_error = decode_pose(msg, self._world_frame), ""
        except FrameError as error:
            self._pose, self._pose_error = None, str(error)
            self._counts["bad_pose"] += 1
            self._warn(str(error))
        self._status_dirty |= bool(self._pose_error) or self._pose_error != before
        self._retry_waiting()

    def _on_tf(self, msg, static: bool) -> None:
        bad = 0
        for stamped in msg.transforms:
            parent, child = stamped.header.frame_id, stamped.child_frame_id
            t, r = stamped.transform.translation, stamped.transform.rotation
            try:
                transform = checked_transform((t.x, t.y, t.z), (r.x, r.y, r.z, r.w))
                self._transforms.add(parent, child, to_nanoseconds(stamped.header.stamp), transform, static)
            except ValueError as error:
                bad += 1
                self._warn(f"bad transform {parent!r} -> {child!r} not kept: {error}")
        if bad:
            self._counts["bad_transforms"] += bad
            self._status_dirty = True
        self._retry_waiting()

    def _retry_waiting(self) -> None:
        """The first frames may beat CameraInfo, the latched pose or /tf_static, and a frame may beat
        the /tf sample at its stamp: the latest such frame waits for them instead of being lost."""
        if self._waiting is not None:
            color, depth, _ = self._waiting
            self._waiting = None
            self._process(color, depth)

    def _hold(self, color_msg: Image, depth_msg: Image, reason: str) -> None:
        if self._waiting is not None:  # only the latest frame waits: the one before is lost, and says why
            waited_for = self._waiting[2]
            self._drop(f"a newer frame arrived while this one waited ({waited_for})", waited_for != NO_CAMERA_INFO)
        self._waiting = (color_msg, depth_msg, reason)

    def _on_color(self, msg: Image) -> None:
        self._offer("color", msg)

    def _on_depth(self, msg: Image) -> None:
        self._offer("depth", msg)

    def _offer(self, kind: str, msg: Image) -> None:
        pair = self._pairs.offer(kind, to_nanoseconds(msg.header.stamp), msg)
        if pair is not None:
            self._process(*pair)

    def _unpaired(self, stamp_ns: int) -> None:
        self._counts["frames_unpaired"] += 1
        self._status_dirty = True
        self._warn(f"unpaired image dropped: no colour/depth partner with stamp {stamp_ns * 1e-9:.9f} s")

    # --- one frame -----------------------------------------------------------------------------
    def _camera_pose(self, depth_msg: Image) -> CameraPose:
        """The optical frame's pose in world_frame at the frame's stamp; TransformError when there is none to trust."""
        if self._pose_source == "topic":
            if self._pose is None:
                raise TransformError(self._pose_error) if self._pose_error == NO_POSE else FrameError(self._pose_error)
            return self._pose
        camera = self._camera_frame or depth_msg.header.frame_id
        if not camera:
            raise TransformError("the depth image names no frame_id and camera_frame is ''")
        stamp_ns = to_nanoseconds(depth_msg.header.stamp)
        try:
            transform = self._transforms.lookup(self._world_frame, camera, stamp_ns, int(self._max_transform_age * 1e9))
            pose = CameraPose.from_arrays(transform.translation, transform.rotation)
        except (TransformError, FrameError) as error:
            self._set_pose_error(f"no camera pose {camera!r} in {self._world_frame!r}: {error}")
            raise TransformError(self._pose_error, getattr(error, "kind", MISSING)) from None
        self._set_pose_error("")
        return pose

    def _set_pose_error(self, reason: str) -> None:
        self._status_dirty |= reason != self._pose_error
        self._pose_error = reason

    def _process(self, color_msg: Image, depth_msg: Image) -> None:
        start = time.perf_counter()
        if self._intrinsics is None and self._intrinsics_error == NO_CAMERA_INFO:
            self._hold(color_msg, depth_msg, NO_CAMERA_INFO)
            return
        try:
            if self._intrinsics is None:
                raise FrameError(self._intrinsics_error)
            pose = self._camera_pose(depth_msg)
            self._had_pose = True
            intrinsics, projector = self._intrinsics, self._projector
            color, depth = decode_frame(color_msg, depth_msg, intrinsics)
            color_map, depth_map = projector.heightmaps(color, depth, intrinsics, pose)
        except TransformError as error:
            # Stale: a newer /tf may still cover this stamp. Missing before any pose: still starting up.
            if error.kind == STALE or not self._had_pose:
                self._hold(color_msg, depth_msg, str(error))
            else:
                self._drop(str(error), without_pose=True)
            return
        except (FrameError, ValueError) as error:
            self._drop(str(error))
            return
        except Exception as error:  # a frame must never take the node down; the count shows it
            self.get_logger().error(f"frame failed unexpectedly: {error!r}", throttle_duration_sec=self._warn_period)
            self._drop(f"internal error {type(error).__name__}: {error}")
            return
        stamp, world = depth_msg.header.stamp, self._world_frame
        self._depth_pub.publish(numpy_to_image(depth_map, "32FC1", stamp, world))
        self._color_pub.publish(numpy_to_image(color_map, "rgb8", stamp, world))
        if self._cloud_pub.get_subscription_count() > 0:  # ~5 MB a frame: only for a listener
            xyz, rgb = projector.points(color, depth, intrinsics, pose, self._cloud_workspace_only)
            self._cloud_pub.publish(xyzrgb_to_pointcloud2(xyz, rgb, stamp, world))
        self._counts["frames_processed"] += 1
        self._last_processing_ms = 1e3 * (time.perf_counter() - start)
        self._status_dirty = True

    def _drop(self, reason: str, without_pose: bool = False) -> None:
        self._counts["frames_dropped"] += 1
        self._counts["frames_without_pose"] += without_pose
        self._last_drop = reason
        self._warn(DROP_PREFIX + reason)
        self._publish_status()

    def _warn(self, text: str) -> None:
        """Throttled per kind of fault (the reason's first words), so a stream of one bad input
        cannot hide a different one; what was held back is counted in the next line."""
        kind = " ".join(text.removeprefix(DROP_PREFIX).replace(":", " ").split()[:2])
        if len(self._warned) > 64:  # reasons start with a fixed phrase; this only guards memory
            self._warned.clear()
        now = time.monotonic()
        last, held = self._warned.get(kind, (-float("inf"), 0))
        if now - last < self._warn_period:
            self._warned[kind] = (last, held + 1)
            return
        self._warned[kind] = (now, 0)
        self.get_logger().warn(text + (f" ({held} more like it since the last report)" if held else ""))

    # --- outputs -------------------------------------------------------------------------------
    def _publish_metadata(self) -> None:
        self._metadata_pub.publish(grid_to_metadata(self._projector.grid, self.get_clock().now().to_msg()))

    def _publish_status(self) -> None:
        status = DiagnosticStatus(name=self.get_name(), hardware_id="heightmap_node")
        healthy = self._intrinsics is not None and not self._pose_error
        status.level = DiagnosticStatus.OK if healthy else DiagnosticStatus.WARN
        status.message = "ok" if healthy else (self._intrinsics_error or self._pose_error)
        values = dict(self._counts, last_processing_ms=f"{self._last_processing_ms:.3f}",
                      last_drop_reason=self._last_drop, camera_pose_source=self._pose_source,
                      frame_waiting=self._waiting[2] if self._waiting else "")
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._status_pub.publish(array)
        self._status_dirty = False

    def _publish_status_if_changed(self) -> None:
        if self._status_dirty:
            self._publish_status()


def main(args=None) -> int:
    return run_node(HeightmapNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
