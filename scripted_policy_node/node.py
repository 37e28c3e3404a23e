"""scripted_policy: a stand-in for policy_node that grasps by a fixed rule (the floors, the oracle and a
colour-only targeted policy).

Same DDS contract as policy_node: heightmaps in, grasp commands out, outcomes back. The `oracle` reads
the ground truth instead of the heightmaps: the latched /grasp_cell/scene markers (a policy proper may
not; the oracle is the ceiling the floors and the learner are measured against). `colour` reads the
same markers' poses and colours and the latched /grasp_cell/target_shape, never the markers' shape
names: it grasps the object whose colour is nearest the target shape's own colour.
`scripted_policy_node --ros-args -p mode:=heuristic` (or `python -m scripted_policy_node.node ...`)
"""

from __future__ import annotations

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import MapMetaData
from rclpy.node import Node
from sensor_msgs.msg import Image
from std_msgs.msg import String
from visualization_msgs.msg import Marker, MarkerArray

from cell_contract import names
from cell_contract.geometry import quaternion_problem
from cell_contract.grid import HeightmapGrid, Workspace
from cell_contract.images import ImageFormatError, image_to_numpy
from cell_contract.listeners import ListenerGate
from cell_contract.messages import grid_from_metadata, pose_stamped
from cell_contract.node_main import run_node
from cell_contract.outcome import is_busy
from cell_contract.params import declare
from cell_contract.qos import EVENT_QUEUE_DEPTH, latched_qos, stream_qos
from cell_contract.shapes import SHAPE_COLOURS
from cell_contract.sim_time import to_nanoseconds

from .floors import ObjectBox, colour_grasp, heuristic_grasp, oracle_grasp, random_grasp

MODES = ("random", "heuristic", "oracle", "colour")
SCENE_MODES = ("oracle", "colour")  # act on the scene markers, not on heightmaps
RESEND_AFTER_S = 30.0


class ScriptedPolicy(Node):
    """Grasps by rule: `random` object cell and rotation, the `heuristic` highest point, the `oracle`
    (the top object of the scene markers at its centre, across its narrowest side), or `colour` (the
    object nearest the target's own colour, grasped as the oracle grasps)."""

    def __init__(self):
        super().__init__("scripted_policy")
        self.mode = declare(self, "mode", "heuristic", "grasp rule", choices=MODES, read_only=True)
        seed = declare(self, "seed", 0, "seed of the random rule", 0, 2**31 - 1, read_only=True)
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}")
        self.command_listeners = declare(self, "command_listeners", 1, "act only once this many subscribers listen to "
                                         "the command topic (the sim, plus e.g. a bag recorder)", 1, 64,
                                         read_only=True)
        self.rng = np.random.default_rng(seed)
        self.grid: HeightmapGrid | None = None
        self.awaiting_after_ns = 0  # act on the first heightmap stamped at or after this
        self.waiting_since = None
        self.last_pick = -1  # oracle, colour: the object id of the last grasp
        self.failed_on: set[int] = set()  # oracle, colour: ids it failed on since its last success
        self.target_shape: str | None = None  # colour: the target in force (/grasp_cell/target_shape), once heard
        self.last_scene: MarkerArray | None = None
        self.command_pub = self.create_publisher(PoseStamped, names.GRASP_COMMAND, stream_qos(EVENT_QUEUE_DEPTH))
        self.listeners = ListenerGate(self)
        self.create_subscription(MapMetaData, names.HEIGHTMAP_METADATA, self._on_metadata, latched_qos())
        if self.mode == "colour":  # subscribed first: a new target and a new scene that arrive together are
            # taken in this order (the sim publishes them so, the executor serves subscriptions in creation order)
            self.create_subscription(String, names.TARGET_SHAPE, self._on_target, latched_qos())
        if self.mode in SCENE_MODES:
            self.create_subscription(MarkerArray, names.SCENE, self._on_scene, latched_qos())
        else:
            self.create_subscription(Image, names.HEIGHTMAP_DEPTH, self._on_depth, stream_qos())
        self.create_subscription(DiagnosticArray, names.OUTCOME, self._on_outcome, stream_qos(EVENT_QUEUE_DEPTH))
        self.create_timer(1.0, self._check_timeout)
        # a state refused only because the sim's subscription is still young is offered again: the oracle's
        # latched scene, or the last heightmap where camera_rate is 0, may be the only one for a while
        self.last_state = None  # (handler, message)
        self.create_timer(0.25, self._offer_again)

    def _on_metadata(self, msg: MapMetaData) -> None:
        try:
            self.grid = grid_from_metadata(msg)
        except (ValueError, TypeError) as error:
            self.get_logger().warn(f"ignoring unusable /heightmap/metadata: {error}", throttle_duration_sec=5.0)

    def _on_target(self, msg: String) -> None:
        if msg.data and msg.data not in SHAPE_COLOURS:
            self.get_logger().warn(f"target {msg.data!r} has no colour of its own: acting as untargeted "
                                   "(the oracle's rule)", throttle_duration_sec=5.0)
        self.target_shape = msg.data
        if self.last_scene is not None:
            self._on_scene(self.last_scene)

    def _on_outcome(self, msg: DiagnosticArray) -> None:
        if msg.status and msg.status[0].name == "grasp":
            self.awaiting_after_ns = to_nanoseconds(msg.header.stamp)
            self.waiting_since = None
            values = {kv.key: kv.value for kv in msg.status[0].values}
            if values.get("success") == "true" or values.get("scene_reset") == "true":
                self.failed_on = set()
            elif self.last_pick >= 0 and not is_busy(msg.status[0].message):  # a busy answer is asked again
                self.failed_on.add(self.last_pick)
            if self.last_scene is not None:  # the state after it may have come first (topics are not ordered)
                self._on_scene(self.last_scene)

    def _ready(self, stamp_ns: int) -> bool:
        """Whether to act on a state stamped `stamp_ns`: not waiting for an outcome, heard, and at or
        after the last outcome."""
        if self.waiting_since is not None:
            return False
        if not self.listeners.ready(self.command_pub, self.command_listeners):
            return False  # a command nobody hears (or not yet) is lost: the state is offered again
        return stamp_ns >= self.awaiting_after_ns

    def _offer_again(self) -> None:
        if self.last_state is not None and self.waiting_since is None:
            handler, msg = self.last_state
            handler(msg)

    def _on_scene(self, msg: MarkerArray) -> None:
        self.last_scene = msg
        self.last_state = (self._on_scene, msg)
        objects = [m for m in msg.markers if m.action == Marker.ADD]
        usable = [m for m in objects if _usable_box(m)]
        if len(usable) < len(objects):
            self.get_logger().warn(f"ignoring {len(objects) - len(usable)} scene markers with a non-finite position, "
                                   "a quaternion that is not unit length or a size that is not positive and finite",
                                   throttle_duration_sec=5.0)
        objects = usable
        if not objects:
            return
        stamp_ns = min(to_nanoseconds(m.header.stamp) for m in objects)
        if self.mode == "colour" and self.target_shape is None:
            return  # no target heard yet: acted on, the scene would get the oracle's grasp
        if not self._ready(stamp_ns):
            return
        boxes = []
        for m in objects:
            p, o, s = m.pose.position, m.pose.orientation, m.scale
            boxes.append(ObjectBox((p.x, p.y, p.z), (o.x, o.y, o.z, o.w), (s.x, s.y, s.z)))
        ids = [m.id for m in objects]
        if self.mode == "colour" and self.target_shape in SHAPE_COLOURS:
            colours = [(m.color.r, m.color.g, m.color.b) for m in objects]
            x, y, z, yaw, self.last_pick = colour_grasp(boxes, colours, SHAPE_COLOURS[self.target_shape], ids,
                                                        self.failed_on, self._workspace())
        else:
            x, y, z, yaw, self.last_pick = oracle_grasp(boxes, ids, self.failed_on, self._workspace())
        self._send(objects[0].header.stamp, x, y, z, yaw)

    def _workspace(self) -> Workspace:
        """The heightmap's workspace once its metadata came, else the cell's default one."""
        return self.grid.workspace if self.grid is not None else Workspace()

    def _on_depth(self, msg: Image) -> None:
        self.last_state = (self._on_depth, msg)
        if self.grid is None or not self._ready(to_nanoseconds(msg.header.stamp)):
            return
        try:
            depth = image_to_numpy(msg)
        except ImageFormatError as error:
            self.get_logger().warn(f"dropped heightmap: {error}", throttle_duration_sec=5.0)
            return
        if depth.shape != self.grid.shape:  # a three-channel image has a 3-tuple shape: never equal
            self.get_logger().warn(f"dropped heightmap: {depth.shape} does not match the grid {self.grid.shape} "
                                   f"of {names.HEIGHTMAP_METADATA}", throttle_duration_sec=5.0)
            return
        if self.mode == "random":
            row, col, yaw = random_grasp(depth, self.rng)
        else:
            row, col, yaw = heuristic_grasp(depth, self.grid.resolution)
        x, y = self.grid.cell_center(row, col)
        height = float(np.nan_to_num(depth[row, col], nan=0.0))
        self._send(msg.header.stamp, x, y, height + self.grid.workspace.z_min, yaw)

    def _send(self, stamp, x: float, y: float, z: float, yaw: float) -> None:
        self.command_pub.publish(pose_stamped(x, y, z, yaw, stamp=stamp))
        self.waiting_since = self.get_clock().now()

    def _check_timeout(self) -> None:
        """A lost outcome must not stall the run: act again on the next heightmap."""
        if self.waiting_since is not None:
            waited = (self.get_clock().now() - self.waiting_since).nanoseconds * 1e-9
            if waited > RESEND_AFTER_S:
                self.get_logger().warn(f"no outcome for {waited:.0f} s; acting on the next state")
                self.waiting_since = None


def _usable_box(marker: Marker) -> bool:
    """Whether a marker describes a box a grasp can aim at: a finite position, a unit quaternion (the
    cell's rule), a positive finite size."""
    p, o, s = marker.pose.position, marker.pose.orientation, marker.scale
    size = np.array([s.x, s.y, s.z])
    return bool(np.isfinite([p.x, p.y, p.z]).all() and quaternion_problem(o.x, o.y, o.z, o.w) is None
                and np.isfinite(size).all() and (size > 0).all())


def main(args=None) -> int:
    return run_node(ScriptedPolicy, args, __doc__)


if __name__ == "__main__":
    main()
