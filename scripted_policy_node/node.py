"""scripted_policy: a stand-in for policy_node that grasps by a fixed rule (the floors).

Same DDS contract as policy_node: heightmaps in, grasp commands out, outcomes back.
`scripted_policy_node --ros-args -p mode:=heuristic` (or `python -m scripted_policy_node.node ...`)
"""

from __future__ import annotations

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import MapMetaData
from rclpy.node import Node
from sensor_msgs.msg import Image

from cell_contract import names
from cell_contract.grid import HeightmapGrid
from cell_contract.images import ImageFormatError, image_to_numpy
from cell_contract.messages import grid_from_metadata, pose_stamped
from cell_contract.node_main import run_node
from cell_contract.params import declare
from cell_contract.qos import EVENT_QUEUE_DEPTH, latched_qos, stream_qos
from cell_contract.sim_time import to_nanoseconds

from .floors import heuristic_grasp, random_grasp

MODES = ("random", "heuristic")
RESEND_AFTER_S = 30.0


class ScriptedPolicy(Node):
    """Grasps by rule: `random` object cell and rotation, or the `heuristic` highest point."""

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
        self.command_pub = self.create_publisher(PoseStamped, names.GRASP_COMMAND, stream_qos(EVENT_QUEUE_DEPTH))
        self.create_subscription(MapMetaData, names.HEIGHTMAP_METADATA, self._on_metadata, latched_qos())
        self.create_subscription(Image, names.HEIGHTMAP_DEPTH, self._on_depth, stream_qos())
        self.create_subscription(DiagnosticArray, names.OUTCOME, self._on_outcome, stream_qos(EVENT_QUEUE_DEPTH))
        self.create_timer(1.0, self._check_timeout)

    def _on_metadata(self, msg: MapMetaData) -> None:
        try:
            self.grid = grid_from_metadata(msg)
        except (ValueError, TypeError) as error:
            self.get_logger().warn(f"ignoring unusable /heightmap/metadata: {error}", throttle_duration_sec=5.0)

    def _on_outcome(self, msg: DiagnosticArray) -> None:
        if msg.status and msg.status[0].name == "grasp":
            self.awaiting_after_ns = to_nanoseconds(msg.header.stamp)
            self.waiting_since = None

    def _on_depth(self, msg: Image) -> None:
        if self.grid is None or self.waiting_since is not None:
            return
        if self.command_pub.get_subscription_count() < self.command_listeners:
            return  # a command nobody hears is lost: act on a later heightmap
        if to_nanoseconds(msg.header.stamp) < self.awaiting_after_ns:
            return
        try:
            depth = image_to_numpy(msg)
        except ImageFormatError as error:
            self.get_logger().warn(f"dropped heightmap: {error}", throttle_duration_sec=5.0)
            return
        if self.mode == "random":
            row, col, yaw = random_grasp(depth, self.rng)
        else:
            row, col, yaw = heuristic_grasp(depth, self.grid.resolution)
        x, y = self.grid.cell_center(row, col)
        height = float(np.nan_to_num(depth[row, col], nan=0.0))
        self.command_pub.publish(pose_stamped(x, y, height + self.grid.workspace.z_min, yaw, stamp=msg.header.stamp))
        self.waiting_since = self.get_clock().now()

    def _check_timeout(self) -> None:
        """A lost outcome must not stall the run: act again on the next heightmap."""
        if self.waiting_since is not None:
            waited = (self.get_clock().now() - self.waiting_since).nanoseconds * 1e-9
            if waited > RESEND_AFTER_S:
                self.get_logger().warn(f"no outcome for {waited:.0f} s; acting on the next heightmap")
                self.waiting_since = None


def main(args=None) -> int:
    return run_node(ScriptedPolicy, args, __doc__)


if __name__ == "__main__":
    main()
