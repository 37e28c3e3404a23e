"""heightmap_node: registered RGB-D frames -> colour/depth heightmaps and a world point cloud.

Subscribes the camera (colour, depth, colour CameraInfo, latched /camera/pose), pairs colour
and depth by exact stamp, and publishes /heightmap/{color,depth} with the frame's stamp,
/heightmap/metadata (latched) and, only while someone listens, /camera/points. The science
is in projection.py; this file only translates messages. See msgs_doc/heightmap_node.md.
"""

from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import MapMetaData
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, PointCloud2

from cell_contract import names
from cell_contract.grid import HeightmapGrid
from cell_contract.liveliness import offer_liveliness
from cell_contract.images import numpy_to_image, xyzrgb_to_pointcloud2
from cell_contract.node_main import run_node
from cell_contract.messages import grid_to_metadata
from cell_contract.pairing import StampPairer
from cell_contract.params import WORKSPACE_PARAMETERS, declare, declare_workspace, workspace_from
from cell_contract.qos import latched_qos, stream_qos
from cell_contract.sim_time import to_nanoseconds

from .frames import decode_frame, decode_intrinsics, decode_pose
from .projection import FrameError, Projector

GRID_PARAMS = WORKSPACE_PARAMETERS + ("resolution",)
MAX_CELLS_PER_SIDE = 4096
STATUS_TOPIC = "~/status"
DROP_PREFIX = "dropped frame: "
NO_CAMERA_INFO = "no camera_info received yet"
NO_POSE = "no camera pose received yet"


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
        self._projector = Projector(grid_from({n: self.get_parameter(n).value for n in GRID_PARAMS}))
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        self._pairs: StampPairer[Image] = StampPairer(self._queue_size, on_unpaired=self._unpaired)
        self._intrinsics, self._intrinsics_error = None, NO_CAMERA_INFO
        self._pose, self._pose_error = None, NO_POSE
        self._waiting: tuple[Image, Image] | None = None  # one frame that came before both
        self._counts = {"frames_processed": 0, "frames_dropped": 0, "frames_unpaired": 0,
                        "bad_camera_info": 0, "bad_pose": 0}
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

        self.create_subscription(Image, names.COLOR_IMAGE, self._on_color, stream_qos())
        self.create_subscription(Image, names.DEPTH_IMAGE, self._on_depth, stream_qos())
        self.create_subscription(CameraInfo, names.COLOR_CAMERA_INFO, self._on_camera_info, stream_qos())
        self.create_subscription(PoseStamped, names.CAMERA_POSE, self._on_pose, latched_qos())
        self.create_timer(1.0, self._publish_status_if_changed)

        self._publish_metadata()
        self._publish_status()
        grid = self._projector.grid
        self.get_logger().info(f"heightmaps {grid.width}x{grid.height} at {grid.resolution} m, workspace {grid.workspace}")

    # --- parameters: validate the whole new set first, then rebuild the grid -----------------
    def _check_parameters(self, parameters) -> SetParametersResult:
        values = {name: self.get_parameter(name).value for name in GRID_PARAMS}
        values.update({p.name: p.value for p in parameters if p.name in GRID_PARAMS})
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
            self._pose, self._pose_error = decode_pose(msg), ""
        except FrameError as error:
            self._pose, self._pose_error = None, str(error)
            self._counts["bad_pose"] += 1
            self._warn(str(error))
        self._status_dirty |= bool(self._pose_error) or self._pose_error != before
        self._retry_waiting()

    def _retry_waiting(self) -> None:
        """The first frames may beat CameraInfo or the latched pose (the sim sends the pose
        after the images): the latest such frame waits for them instead of being lost."""
        if self._waiting is not None and self._intrinsics is not None and self._pose is not None:
            color, depth = self._waiting
            self._waiting = None
            self._process(color, depth)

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
    def _process(self, color_msg: Image, depth_msg: Image) -> None:
        start = time.perf_counter()
        never_received = (self._intrinsics is None and self._intrinsics_error == NO_CAMERA_INFO) or (
            self._pose is None and self._pose_error == NO_POSE)
        if never_received:
            if self._waiting is not None:
                self._drop("a newer frame arrived while waiting for the first camera_info and pose")
            self._waiting = (color_msg, depth_msg)
            return
        try:
            if self._intrinsics is None:
                raise FrameError(self._intrinsics_error)
            if self._pose is None:
                raise FrameError(self._pose_error)
            intrinsics, pose, projector = self._intrinsics, self._pose, self._projector
            color, depth = decode_frame(color_msg, depth_msg, intrinsics)
            color_map, depth_map = projector.heightmaps(color, depth, intrinsics, pose)
        except (FrameError, ValueError) as error:
            self._drop(str(error))
            return
        except Exception as error:  # a frame must never take the node down; the count shows it
            self.get_logger().error(f"frame failed unexpectedly: {error!r}", throttle_duration_sec=self._warn_period)
            self._drop(f"internal error {type(error).__name__}: {error}")
            return
        stamp = depth_msg.header.stamp
        self._depth_pub.publish(numpy_to_image(depth_map, "32FC1", stamp, names.WORLD_FRAME))
        self._color_pub.publish(numpy_to_image(color_map, "rgb8", stamp, names.WORLD_FRAME))
        if self._cloud_pub.get_subscription_count() > 0:  # ~5 MB a frame: only for a listener
            xyz, rgb = projector.points(color, depth, intrinsics, pose, self._cloud_workspace_only)
            self._cloud_pub.publish(xyzrgb_to_pointcloud2(xyz, rgb, stamp, names.WORLD_FRAME))
        self._counts["frames_processed"] += 1
        self._last_processing_ms = 1e3 * (time.perf_counter() - start)
        self._status_dirty = True

    def _drop(self, reason: str) -> None:
        self._counts["frames_dropped"] += 1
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
        healthy = self._intrinsics is not None and self._pose is not None
        status.level = DiagnosticStatus.OK if healthy else DiagnosticStatus.WARN
        status.message = "ok" if healthy else (self._intrinsics_error or self._pose_error)
        values = dict(self._counts, last_processing_ms=f"{self._last_processing_ms:.3f}",
                      last_drop_reason=self._last_drop)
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
