"""One cell's messages as Rerun entities: the single copy of what the viewer logs where, for a live cell, a bag
and a run directory alike.

Messages are read by field name, so rclpy's messages (live) and rosbags' (a bag) both work. Every entity of the
cell lies under its root (the cell's label in a fleet, '' for a single cell); ENTITIES says what is where (and
msgs_doc/viewer.md, for users). Each item is logged on two timelines: `sim_time` (the message's sim-time stamp;
metrics, stamped with the policy's own clock, at the cell's latest sim time) and `attempt` (the cell's grasp
attempts executed so far, from its outcomes).
"""

from __future__ import annotations

import math

import numpy as np
import rerun as rr

from cell_contract import names
from cell_contract.compressed import decode_color, decode_depth
from cell_contract.geometry import quaternion_to_yaw
from cell_contract.grid import HeightmapGrid
from cell_contract.images import (color_to_rgb, depth_to_metres, image_to_numpy, intrinsics_from_camera_info,
                                  pointcloud2_to_xyzrgb)
from cell_contract.messages import grid_from_metadata
from cell_contract.outcome import Outcome, from_status
from cell_contract.sim_time import to_nanoseconds

from .tf_tree import FrameTree

SIM_TIME, ATTEMPT = "sim_time", "attempt"  # the timelines
# entity (under the cell's root) -> what it shows
ENTITIES = {
    "world": "3D, z up, metres, frame `world`",
    "world/workspace": "Boxes3D: the workspace box (the heightmap grid's, from /heightmap/metadata)",
    "world/points": "Points3D: /camera/points, xyz + rgb in world",
    "world/scene": "Boxes3D: /grasp_cell/scene, one box per object (label = shape)",
    "world/tf/<frame>": "Transform3D + axes: each /tf and /tf_static frame, composed into world",
    "world/camera": "Transform3D: /camera/pose, the colour camera's optical frame in world",
    "world/camera/image": "Pinhole: /camera/color/camera_info (K, size; x right, y down, z forward)",
    "world/camera/image/rgb": "Image: /camera/color/image_raw (or its compressed transport)",
    "world/camera/image/depth": "DepthImage (metres): /camera/depth/image_raw, unprojected through the pinhole",
    "world/action": "Arrows3D + Points3D: the last command: a grasp's centre and closing direction, a push's start "
                    "and direction",
    "heightmap/color": "Image: /heightmap/color",
    "heightmap/color/action": "Points2D + Arrows2D: the command on the heightmap (pixel = column, row)",
    "heightmap/depth": "DepthImage: /heightmap/depth, height above z_min in metres",
    "q_maps/grasp": "Image (float32): /policy/q_maps, grasp Q at each cell's best rotation",
    "q_maps/push": "Image (float32): /policy/q_maps, push Q at each cell's best rotation",
    "q_maps/chosen": "Image (float32): /policy/q_maps, the chosen primitive's Q at the chosen rotation",
    "q_maps/chosen/action": "Points2D + Arrows2D: the command on the Q map",
    "outcomes": "TextLog: each outcome (what was lifted, double lifts, pushes that moved something, rejections)",
    "outcomes/grasp_success": "Scalars: 1 / 0 per executed grasp",
    "outcomes/success_rate": "Scalars: the running grasp success rate of the outcomes seen",
    "outcomes/push_moved": "Scalars: 1 / 0 per executed push (did it move an object)",
    "outcomes/double_lift": "Scalars: 1 per grasp that lifted more than one object",
    "metrics/success_rate_50": "Scalars: /policy/metrics (or attempts.csv offline: the last 50 grasps)",
    "metrics/loss": "Scalars: /policy/metrics or attempts.csv, the online step's loss",
    "metrics/epsilon": "Scalars: /policy/metrics or attempts.csv, exploration",
}
# the cell's topics the viewer reads (relative names)
TOPICS = (names.COLOR_IMAGE, names.DEPTH_IMAGE, names.COLOR_IMAGE_COMPRESSED, names.DEPTH_IMAGE_COMPRESSED,
          names.COLOR_CAMERA_INFO, names.CAMERA_POSE, names.TF, names.TF_STATIC, names.SCENE, names.POINT_CLOUD,
          names.HEIGHTMAP_METADATA, names.HEIGHTMAP_COLOR, names.HEIGHTMAP_DEPTH, names.Q_MAPS, names.GRASP_COMMAND,
          names.PUSH_COMMAND, names.OUTCOME, names.POLICY_METRICS)
Q_MAP_ENTITIES = dict(zip(names.Q_MAPS_LAYERS, ("q_maps/grasp", "q_maps/push", "q_maps/chosen")))
METRICS = ("success_rate_50", "loss", "epsilon")
COLOURS = {"grasp": (40, 200, 80), "push": (255, 150, 30)}
GRASP_HALF_WIDTH_M = 0.04  # drawn finger opening: the closing direction's arrows start this far from the centre
PUSH_LENGTH_M = 0.1  # drawn length of a push's direction
ARROW_CELLS = 20  # on the heightmap


class CellLog:
    """Logs one cell's messages (`on_message(relative topic, msg)`) into `stream` under `root`."""

    def __init__(self, stream: rr.RecordingStream, root: str = "", grid: HeightmapGrid | None = None) -> None:
        self.rec, self.root = stream, root.strip("/")
        self.grid = grid or HeightmapGrid()
        self.frames = FrameTree(names.WORLD_FRAME)
        self.sim_ns = 0  # the latest sim time seen
        self.attempt = 0
        self.grasps = self.lifted = 0
        self.handlers = {
            names.COLOR_IMAGE: self._color, names.DEPTH_IMAGE: self._depth,
            names.COLOR_IMAGE_COMPRESSED: self._color_compressed, names.DEPTH_IMAGE_COMPRESSED: self._depth_compressed,
            names.COLOR_CAMERA_INFO: self._camera_info, names.CAMERA_POSE: self._camera_pose,
            names.TF: self._tf, names.TF_STATIC: self._tf, names.SCENE: self._scene, names.POINT_CLOUD: self._points,
            names.HEIGHTMAP_METADATA: self._metadata, names.HEIGHTMAP_COLOR: self._heightmap_color,
            names.HEIGHTMAP_DEPTH: self._heightmap_depth, names.Q_MAPS: self._q_maps,
            names.GRASP_COMMAND: lambda m: self._command("grasp", m), names.PUSH_COMMAND: lambda m: self._command("push", m),
            names.OUTCOME: self._outcome_array, names.POLICY_METRICS: self._metrics,
        }
        self.rec.log(self.path("world"), rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._workspace()

    def path(self, entity: str) -> str:
        return f"/{self.root}/{entity}" if self.root else f"/{entity}"

    def on_message(self, topic: str, msg) -> None:
        """Log one message of the cell's relative `topic`; raises ValueError (with the reason) on a bad one."""
        self.handlers[topic](msg)

    # --- time ------------------------------------------------------------------------------
    def at(self, stamp_ns: int | None = None) -> None:
        """Set both timelines for what is logged next: sim time `stamp_ns` (None: the latest seen)."""
        if stamp_ns is not None and stamp_ns > 0:
            self.sim_ns = max(self.sim_ns, stamp_ns)
        when = stamp_ns if stamp_ns is not None and stamp_ns > 0 else self.sim_ns
        self.rec.set_time(SIM_TIME, duration=when * 1e-9)
        self.rec.set_time(ATTEMPT, sequence=self.attempt)

    def _stamped(self, msg) -> None:
        self.at(to_nanoseconds(msg.header.stamp))

    # --- the camera --------------------------------------------------------------------------
    def _color(self, msg) -> None:
        self._stamped(msg)
        self.rec.log(self.path("world/camera/image/rgb"), rr.Image(color_to_rgb(image_to_numpy(msg), msg.encoding)))

    def _depth(self, msg) -> None:
        self._stamped(msg)
        self._log_depth(depth_to_metres(image_to_numpy(msg), msg.encoding))

    def _color_compressed(self, msg) -> None:
        self._stamped(msg)
        self.rec.log(self.path("world/camera/image/rgb"), rr.Image(decode_color(msg)))

    def _depth_compressed(self, msg) -> None:
        self._stamped(msg)
        self._log_depth(depth_to_metres(*decode_depth(msg)))

    def _log_depth(self, metres: np.ndarray) -> None:
        self.rec.log(self.path("world/camera/image/depth"), rr.DepthImage(np.nan_to_num(metres, nan=0.0), meter=1.0))

    def _camera_info(self, msg) -> None:
        intrinsics = intrinsics_from_camera_info(msg)
        self._stamped(msg)
        self.rec.log(self.path("world/camera/image"), rr.Pinhole(
            image_from_camera=intrinsics.k_matrix(), resolution=[intrinsics.width, intrinsics.height],
            camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.1))

    def _camera_pose(self, msg) -> None:
        self._stamped(msg)
        p, o = msg.pose.position, msg.pose.orientation
        self.rec.log(self.path("world/camera"), rr.Transform3D(translation=[p.x, p.y, p.z],
                                                               quaternion=rr.Quaternion(xyzw=[o.x, o.y, o.z, o.w])))

    def _tf(self, msg) -> None:
        for stamped in msg.transforms:
            t, r = stamped.transform.translation, stamped.transform.rotation
            self.frames.update(stamped.header.frame_id, stamped.child_frame_id, (t.x, t.y, t.z), (r.x, r.y, r.z, r.w))
        if msg.transforms:
            self._stamped(msg.transforms[0])
        for frame, pose in self.frames.poses().items():
            self.rec.log(self.path(f"world/tf/{frame}"),
                         rr.Transform3D(translation=pose.translation, quaternion=rr.Quaternion(xyzw=pose.quaternion)),
                         rr.TransformAxes3D(0.05))

    def _scene(self, msg) -> None:
        markers = [m for m in msg.markers if m.action == 0]  # ADD; the array's DELETEALL clears the last one
        stamps = [to_nanoseconds(m.header.stamp) for m in markers]
        self.at(max(stamps) if stamps else None)
        self.rec.log(self.path("world/scene"), rr.Boxes3D(
            centers=[[m.pose.position.x, m.pose.position.y, m.pose.position.z] for m in markers],
            half_sizes=[[m.scale.x / 2, m.scale.y / 2, m.scale.z / 2] for m in markers],
            quaternions=[rr.Quaternion(xyzw=[m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
                                             m.pose.orientation.w]) for m in markers],
            colors=[[m.color.r, m.color.g, m.color.b, 0.5] for m in markers],
            labels=[m.ns for m in markers]))

    def _points(self, msg) -> None:
        self._stamped(msg)
        xyz, rgb = pointcloud2_to_xyzrgb(msg)
        self.rec.log(self.path("world/points"), rr.Points3D(xyz, colors=rgb, radii=0.002))

    # --- the heightmaps and the policy ------------------------------------------------------
    def _metadata(self, msg) -> None:
        self.grid = grid_from_metadata(msg, self.grid.workspace.z_max)
        self._workspace()

    def _workspace(self) -> None:
        ws = self.grid.workspace
        self.rec.log(self.path("world/workspace"), rr.Boxes3D(
            mins=[[ws.x_min, ws.y_min, ws.z_min]], sizes=[[ws.x_max - ws.x_min, ws.y_max - ws.y_min, ws.z_max - ws.z_min]],
            colors=[[200, 200, 200]], labels=["workspace"]), static=True)

    def _heightmap_color(self, msg) -> None:
        self._stamped(msg)
        self.rec.log(self.path("heightmap/color"), rr.Image(color_to_rgb(image_to_numpy(msg), msg.encoding)))

    def _heightmap_depth(self, msg) -> None:
        self._stamped(msg)
        heights = np.nan_to_num(image_to_numpy(msg), nan=0.0)
        self.rec.log(self.path("heightmap/depth"), rr.DepthImage(heights, meter=1.0, colormap="turbo"))

    def _q_maps(self, msg) -> None:
        if msg.encoding != "32FC3":
            raise ValueError(f"Q maps encoding {msg.encoding!r}, expected 32FC3")
        layers = image_to_numpy(msg)
        self._stamped(msg)
        for k, layer in enumerate(names.Q_MAPS_LAYERS):
            self.rec.log(self.path(Q_MAP_ENTITIES[layer]), rr.Image(np.ascontiguousarray(layers[..., k])))

    def _command(self, primitive: str, msg) -> None:
        p, o = msg.pose.position, msg.pose.orientation
        self._stamped(msg)  # the state it was decided on
        self.log_action(primitive, p.x, p.y, p.z, quaternion_to_yaw(o.x, o.y, o.z, o.w))

    def log_action(self, primitive: str, x: float, y: float, z: float, yaw: float) -> None:
        """A command, in 3D and on the heightmap and chosen Q map (the timelines already set)."""
        if not all(math.isfinite(v) for v in (x, y, z, yaw)):
            raise ValueError(f"{primitive} at ({x}, {y}, {z}, yaw {yaw}) is not finite")
        colour, direction = COLOURS.get(primitive, (255, 255, 255)), np.array([math.cos(yaw), math.sin(yaw), 0.0])
        centre = np.array([x, y, z])
        if primitive == "grasp":  # the fingers close along the yaw, towards the centre
            origins = [centre - GRASP_HALF_WIDTH_M * direction, centre + GRASP_HALF_WIDTH_M * direction]
            vectors = [0.8 * GRASP_HALF_WIDTH_M * direction, -0.8 * GRASP_HALF_WIDTH_M * direction]
        else:
            origins, vectors = [centre], [PUSH_LENGTH_M * direction]
        self.rec.log(self.path("world/action"), rr.Arrows3D(origins=origins, vectors=vectors, colors=[colour],
                                                            radii=0.003),
                     rr.Points3D([centre], colors=[colour], radii=0.006, labels=[primitive]))
        row, col = self.grid.cell_of(x, y)
        pixel = [float(col) + 0.5, float(row) + 0.5]  # the grid's row = y, column = x
        arrow = [ARROW_CELLS * direction[0], ARROW_CELLS * direction[1]]
        for entity in ("heightmap/color/action", "q_maps/chosen/action"):
            self.rec.log(self.path(entity), rr.Points2D([pixel], colors=[colour], radii=3, labels=[primitive]),
                         rr.Arrows2D(origins=[pixel], vectors=[arrow], colors=[colour]))

    # --- outcomes and metrics ---------------------------------------------------------------
    def _outcome_array(self, msg) -> None:
        stamp = to_nanoseconds(msg.header.stamp)
        for status in msg.status:
            self.log_outcome(from_status(status, stamp))

    def log_outcome(self, outcome: Outcome) -> None:
        if outcome.executed and outcome.primitive == "grasp":
            self.attempt = max(self.attempt, outcome.attempt)
        self.at(outcome.stamp_ns)
        self.rec.log(self.path("outcomes"), rr.TextLog(describe(outcome), level="INFO" if outcome.executed else "WARN"))
        if not outcome.executed:
            return
        if outcome.primitive == "grasp":
            self.grasps += 1
            self.lifted += outcome.success
            self.rec.log(self.path("outcomes/grasp_success"), rr.Scalars([float(outcome.success)]))
            self.rec.log(self.path("outcomes/success_rate"), rr.Scalars([self.lifted / self.grasps]))
            self.rec.log(self.path("outcomes/double_lift"), rr.Scalars([float(outcome.double_lift)]))
        else:
            self.rec.log(self.path("outcomes/push_moved"), rr.Scalars([float(outcome.success)]))

    def _metrics(self, msg) -> None:
        for status in msg.status:
            self.log_metrics({kv.key: kv.value for kv in status.values})

    def log_metrics(self, values: dict) -> None:
        """The policy's figures (strings or numbers); the attempt they come with moves the attempt timeline."""
        try:
            self.attempt = max(self.attempt, int(values.get("attempt", self.attempt)))
        except ValueError:
            pass
        self.at(None)
        for key in METRICS:
            try:
                value = float(values[key])
            except (KeyError, TypeError, ValueError):
                continue
            if math.isfinite(value):
                self.rec.log(self.path(f"metrics/{key}"), rr.Scalars([value]))


def describe(outcome: Outcome) -> str:
    """An outcome in one line, for the text log."""
    if not outcome.executed:
        return f"{outcome.primitive} rejected: {outcome.message}"
    if outcome.primitive == "grasp":
        what = (f"lifted {outcome.lifted_shapes or outcome.object_shape}" + (" (double lift)" if outcome.double_lift else "")
                if outcome.success else "nothing lifted")
        text = f"grasp #{outcome.attempt}: {what}"
        if outcome.target_shape:
            text += f", target {outcome.target_shape} {'hit' if outcome.target_hit else 'missed'}"
    else:
        text = f"push: {'moved ' + (outcome.object_shape or 'an object') if outcome.success else 'moved nothing'}"
    text += f"; {outcome.objects_remaining} objects left"
    if outcome.scene_reset:
        text += f"; scene reset ({outcome.reset_reason or 'reset'})"
    return text
