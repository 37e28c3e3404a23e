"""One cell as the policy node sees it: its topics, its loop state, and the health of its link to the sim.

The node routes messages between its ports and the loop; a port owns what concerns its one cell alone:
turning its heightmap pair into an observation, sending its command once its sim can hear it, noticing its
sim leave or be replaced, asking it for a frame, and publishing its Q map and metrics.
"""

from __future__ import annotations

import math
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import MapMetaData
from rclpy.publisher import Publisher
from sensor_msgs.msg import Image
from std_msgs.msg import String
from std_srvs.srv import Trigger

from cell_contract import names
from cell_contract.grid import HeightmapGrid
from cell_contract.images import ImageFormatError, color_to_rgb, image_to_numpy, numpy_to_image
from cell_contract.listeners import ListenerGate
from cell_contract.liveliness import LivelinessWatch, offer_liveliness
from cell_contract.messages import grid_from_metadata, pose_stamped
from cell_contract.pairing import StampPairer
from cell_contract.qos import EVENT_QUEUE_DEPTH, latched_qos, stream_qos
from cell_contract.sim_time import to_time_msg

from .first_decision import FirstDecisionHold
from .loop import CellLoop, Pending
from .state import Observation
from .visual import q_map_layers, q_map_picture

MAX_PENDING_IMAGES = 8  # unpaired heightmap images kept per topic
COMMAND_WAIT_WARN_S = 5.0  # a command held back this long (no sim listens yet) is logged with who does listen
SIM_GONE_AFTER_S = 1.0  # fleet: a command topic without its sim this long = the cell went away mid-primitive


class CellPort:
    """One cell's topics (under its namespace in a fleet) and its own `CellLoop`."""

    def __init__(self, node, namespace: str, grid: HeightmapGrid, max_attempts: int, listeners: ListenerGate) -> None:
        self.node, self.listeners = node, listeners
        self.namespace = namespace
        self.label = names.cell_label(namespace) if namespace else ""
        self.prefix = f"{self.label}: " if self.label else ""  # of the log lines about this cell
        self.cell = CellLoop(grid, max_attempts=max_attempts)
        self.pairs = StampPairer(MAX_PENDING_IMAGES)
        self.last_loss, self.last_stats = float("nan"), None
        self.last_reset_request = 0.0
        self.reset_future = None
        self.sim_missing_since: float | None = None
        self.sim_endpoints: frozenset = frozenset()  # the sim's command subscriptions when the command went out
        self.last_sim_check = 0.0
        topic = self.topic
        stream, event = stream_qos(), stream_qos(EVENT_QUEUE_DEPTH)
        self.grasp_pub = node.create_publisher(PoseStamped, topic(names.GRASP_COMMAND), event)
        self.push_pub = node.create_publisher(PoseStamped, topic(names.PUSH_COMMAND), event)
        # with a liveliness lease: the cell's sim notices when this learner stops answering
        self.metrics_pub = node.create_publisher(DiagnosticArray, topic(names.POLICY_METRICS),
                                                 offer_liveliness(stream_qos()))
        self.q_map_pub = node.create_publisher(Image, topic(names.Q_MAP), stream)
        self.q_maps_pub = node.create_publisher(Image, topic(names.Q_MAPS), stream)
        log = node.get_logger()
        self.first_decision = FirstDecisionHold(lambda text: log.warn(f"{self.prefix}{text}"),
                                                lambda text: log.info(f"{self.prefix}{text}"))
        node.create_subscription(Image, topic(names.HEIGHTMAP_COLOR), lambda m: node._on_image(self, "color", m), stream)
        node.create_subscription(Image, topic(names.HEIGHTMAP_DEPTH), lambda m: node._on_image(self, "depth", m), stream)
        node.create_subscription(MapMetaData, topic(names.HEIGHTMAP_METADATA), lambda m: node._on_metadata(self, m),
                                 latched_qos())
        node.create_subscription(DiagnosticArray, topic(names.OUTCOME), lambda m: node._on_outcome(self, m), event)
        node.create_subscription(String, topic(names.TARGET_SHAPE),
                                 lambda m: node.conditioning.on_target_topic(m, self.label), latched_qos())
        self.reset_client = node.create_client(Trigger, topic(names.RESET_SCENE_SERVICE))
        # a stopped or cut-off sim or heightmap node, told apart from a slow one (cell_contract.liveliness)
        self.sim_watch = LivelinessWatch(node, DiagnosticArray, topic(names.OUTCOME), f"{self.prefix}{names.SIM_NODE}")
        self.heightmap_watch = LivelinessWatch(node, DiagnosticArray, topic(names.HEIGHTMAP_STATUS),
                                               f"{self.prefix}heightmap_node")

    def note_learnt(self, step) -> None:
        """Keep a learnt step's update figures for this cell's metrics (a step that trained nothing keeps the last)."""
        if step.stats is not None and not math.isnan(step.stats.loss):
            self.last_stats, self.last_loss = step.stats, step.stats.loss

    def command_publisher(self) -> Publisher:
        """The publisher of the pending command's primitive (grasp or push)."""
        return self.grasp_pub if self.cell.pending.decision.primitive == "grasp" else self.push_pub

    def topic(self, name: str) -> str:
        return names.absolute(name, self.namespace) if self.namespace else name

    def where(self, name: str) -> str:
        """A topic as log lines name it."""
        return self.topic(name) if self.namespace else "/" + name

    # --- in --------------------------------------------------------------------------------
    def observation(self, color_msg: Image, depth_msg: Image, stamp: int) -> Observation | None:
        """The heightmap pair as an observation, or None (logged) when it is unusable or off the grid."""
        log = self.node.get_logger()
        try:
            color = color_to_rgb(image_to_numpy(color_msg), color_msg.encoding)
            if depth_msg.encoding != "32FC1":
                raise ImageFormatError(f"depth heightmap encoding {depth_msg.encoding!r}, expected 32FC1")
            observation = Observation(color.copy(), image_to_numpy(depth_msg), stamp_ns=stamp)
        except (ImageFormatError, ValueError) as error:
            log.warn(f"dropping heightmap pair: {error}", throttle_duration_sec=5.0)
            return None
        if observation.shape != self.cell.grid.shape:
            log.warn(f"heightmap {observation.shape} does not match the grid {self.cell.grid.shape}; "
                     f"waiting for {self.where(names.HEIGHTMAP_METADATA)}", throttle_duration_sec=5.0)
            return None
        return observation

    def take_grid(self, msg: MapMetaData, loop) -> bool:
        """A new /heightmap/metadata: the cell's grid from now on (False, logged, when it is unusable)."""
        log = self.node.get_logger()
        try:
            grid = grid_from_metadata(msg, self.cell.grid.workspace.z_max)
        except (ValueError, TypeError) as error:
            log.warn(f"ignoring unusable {self.where(names.HEIGHTMAP_METADATA)}: {error}", throttle_duration_sec=5.0)
            return False
        old = self.cell.grid
        reason = loop.new_grid(self.cell, grid)
        if reason:
            log.warn(f"ignoring {self.where(names.HEIGHTMAP_METADATA)}: {reason}", throttle_duration_sec=5.0)
            return False
        if grid.shape != old.shape:
            self.pairs.clear()  # validated against the old grid: forget them
        if grid != old:
            ws = grid.workspace
            log.info(f"{self.label + ' ' if self.label else ''}heightmap grid: {grid.height}x{grid.width} "
                     f"at {grid.resolution:.4g} m from ({ws.x_min:.3f}, {ws.y_min:.3f})")
        return True

    def holds_first_decision(self, minimum: int, timeout_s: float) -> bool:
        """True while the cell's first decision waits for `minimum` /policy/q_maps subscribers (policy_node.first_decision)."""
        return self.first_decision.holds(minimum, timeout_s, lambda n: self.listeners.ready(self.q_maps_pub, n))

    # --- the link to the sim ---------------------------------------------------------------
    def send(self, min_listeners: int, fleet: bool) -> bool:
        """Publish the pending command once the sim listens (a command nobody hears is lost); True if sent."""
        pending = self.cell.pending
        publisher = self.command_publisher()
        # a fleet's cells may have more listeners than their sim (a runner's monitor): wait for the sim itself
        sim = names.SIM_NODE if fleet else None
        if not self.listeners.ready(publisher, min_listeners, sim):
            if self.cell.waited() > COMMAND_WAIT_WARN_S:  # the watchdog retries; say why a cell stands still
                heard_by = sorted(self.listeners.nodes(publisher).values())
                self.node.get_logger().warn(
                    f"{publisher.topic_name}: the {pending.decision.primitive} waits {self.cell.waited():.0f} s for "
                    f"{sim or str(min_listeners) + ' listener(s)'}; listening: {heard_by or 'nobody'}",
                    throttle_duration_sec=10.0)
            return False
        # stamped with the state decided on
        publisher.publish(pose_stamped(*pending.pose, stamp=to_time_msg(pending.state.stamp_ns * 1e-9)))
        if fleet:
            self.sim_endpoints = self.listeners.endpoints(publisher, names.SIM_NODE)
        return True

    def sim_gone(self) -> bool:
        """The cell's sim no longer listens to its commands (it was killed) for SIM_GONE_AFTER_S (other
        listeners, such as a runner's monitor, do not count)."""
        if self.listeners.endpoints(self.command_publisher(), names.SIM_NODE):
            self.sim_missing_since = None
            return False
        now = time.monotonic()
        if self.sim_missing_since is None:
            self.sim_missing_since = now
        if now - self.sim_missing_since < SIM_GONE_AFTER_S:
            return False
        self.sim_missing_since = None
        return True

    def sim_replaced(self) -> bool:
        """A sim subscribes to the cell's commands that did not when the command in flight went out (checked
        once a second: a graph query)."""
        now = time.monotonic()
        if not self.sim_endpoints or now - self.last_sim_check < 1.0:
            return False
        self.last_sim_check = now
        # read the graph itself: a killed sim's lease can run out as its successor joins, the count unchanged
        now_listening = frozenset(bytes(info.endpoint_gid) for info in
                                  self.node.get_subscriptions_info_by_topic(self.command_publisher().topic_name)
                                  if info.node_name == names.SIM_NODE)
        return bool(now_listening - self.sim_endpoints)

    def hung(self) -> list[LivelinessWatch]:
        """The cell's nodes that lost their liveliness (stopped or cut off; a slow one stays alive)."""
        return [watch for watch in (self.sim_watch, self.heightmap_watch) if watch.lapsed]

    def describe_nodes(self) -> str:
        """For a time-out's log line: which of the cell's nodes are hung, which merely slow."""
        return "; ".join(watch.describe() for watch in (self.sim_watch, self.heightmap_watch))

    def liveliness_values(self) -> dict:
        return {"sim_alive": int(not self.sim_watch.lapsed), "sim_lapses": self.sim_watch.lapses,
                "heightmap_alive": int(not self.heightmap_watch.lapsed), "heightmap_lapses": self.heightmap_watch.lapses}

    def request_frame(self, after: float, waited: float) -> None:
        """Ask the sim for a new scene (and so a frame) when no usable heightmap came for `after` s.

        Not while the sim or the heightmap node is stopped: the request would wait in DDS and the new scene
        come after the frames still queued in the stopped node, so the first heightmap acted on once it
        resumes would show a scene already replaced, and the command decided on it would run in another."""
        now = time.monotonic()
        if after <= 0 or waited < after or now - self.last_reset_request < after or self.hung():
            return
        if self.reset_future is not None and not self.reset_future.done():
            # unanswered for request_frame_after s: the server that took it is gone (a killed sim); ask again
            self.reset_client.remove_pending_request(self.reset_future)
            self.reset_future = None
        if not self.reset_client.service_is_ready():
            return
        self.last_reset_request = now
        self.node.get_logger().info(f"{self.prefix}no usable heightmap for {waited:.1f} s: asking for a new scene")
        self.reset_future = self.reset_client.call_async(Trigger.Request())
        self.cell.counts["resets_requested"] += 1  # counted once sent (a stop can make the call raise)

    # --- out -------------------------------------------------------------------------------
    def publish_q_map(self, pending: Pending) -> None:
        """The decision's Q maps, each topic only while someone subscribes (a viewer, RViz): the picture
        (/policy/q_map) and the float layers (/policy/q_maps)."""
        d = pending.decision
        if d.q_maps is None:
            return
        stamp = to_time_msg(pending.state.stamp_ns * 1e-9)
        if self.q_map_pub.get_subscription_count() > 0:
            picture = q_map_picture(d.q_map(), d.row, d.col, pending.pose[3])
            self.q_map_pub.publish(numpy_to_image(picture, "rgb8", stamp, names.WORLD_FRAME))
        if self.q_maps_pub.get_subscription_count() > 0:
            layers = q_map_layers(d.q_maps.float().cpu().numpy(), d.primitive_index, d.rotation)
            self.q_maps_pub.publish(numpy_to_image(layers, "32FC3", stamp, names.WORLD_FRAME))

    def publish_metrics(self, values: dict) -> None:
        status = DiagnosticStatus(name="policy_node", hardware_id="policy_node", message=self.cell.phase)
        warn = self.cell.counts["timeouts"] or self.cell.counts["lost_states"]
        status.level = DiagnosticStatus.WARN if warn else DiagnosticStatus.OK
        status.values = [KeyValue(key=k, value=(f"{v:.6g}" if isinstance(v, float) else str(v))) for k, v in values.items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.node.get_clock().now().to_msg()
        self.metrics_pub.publish(array)
