"""The live viewer: a ROS node of its own (`grasp_cell_viewer`) that subscribes to a cell, or to each cell of a
fleet, and logs what comes into Rerun (grasp_cell.view.cell_log).

It only listens, so the cell runs as it would without it, except for what a listener switches on: the heightmap
node's /camera/points and the policy's /policy/q_maps are computed only while someone subscribes. A bad message is
said once per topic and skipped; a topic that had messages and then none for `silence_s` (a stopped cell) is said
once, and the viewer keeps going.
"""

from __future__ import annotations

import threading

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import MapMetaData
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2
from visualization_msgs.msg import MarkerArray

from cell_contract import names
from cell_contract.qos import event_qos, latched_qos, stream_qos

from .cell_log import TOPICS, CellLog
from .coverage import OPTIONAL_TOPICS, TopicCoverage, missing_lines

try:  # not among the pip wheels: built by `make` (interfaces/); without it, no frames
    from tf2_msgs.msg import TFMessage
except ImportError:  # pragma: no cover - depends on the install
    TFMessage = None

MESSAGE_TYPES = {
    names.COLOR_IMAGE: Image, names.DEPTH_IMAGE: Image, names.COLOR_IMAGE_COMPRESSED: CompressedImage,
    names.DEPTH_IMAGE_COMPRESSED: CompressedImage, names.COLOR_CAMERA_INFO: CameraInfo, names.CAMERA_POSE: PoseStamped,
    names.TF: TFMessage, names.TF_STATIC: TFMessage, names.SCENE: MarkerArray, names.POINT_CLOUD: PointCloud2,
    names.HEIGHTMAP_METADATA: MapMetaData, names.HEIGHTMAP_COLOR: Image, names.HEIGHTMAP_DEPTH: Image,
    names.Q_MAPS: Image, names.GRASP_COMMAND: PoseStamped, names.PUSH_COMMAND: PoseStamped,
    names.OUTCOME: DiagnosticArray, names.POLICY_METRICS: DiagnosticArray,
}
# the compressed transport is encoded only while subscribed: raw images are what the viewer reads, unless asked
DEFAULT_TOPICS = tuple(t for t in TOPICS if t not in (names.COLOR_IMAGE_COMPRESSED, names.DEPTH_IMAGE_COMPRESSED))
SILENCE_S = 20.0
FIRST_REPORT_S = 15.0  # after this long, the topics that had nothing yet are said once


def parse_remaps(remaps) -> dict[str, str]:
    """['camera/color/image_raw:=/cam/rgb', ...] -> {relative name: name to subscribe}; a relative target stays under
    the cell's namespace, an absolute one is used as it is."""
    table = {}
    for item in remaps or ():
        source, sep, target = item.partition(":=")
        source = source.strip().lstrip("/")
        if not sep or not target.strip() or source not in MESSAGE_TYPES:
            raise ValueError(f"bad remap {item!r}: expected NAME:=NEW_NAME with NAME one of {', '.join(MESSAGE_TYPES)}")
        table[source] = target.strip()
    return table


def resolved(topic: str, namespace: str, remaps: dict[str, str]) -> str:
    target = remaps.get(topic, topic)
    return target if target.startswith("/") else names.absolute(target, namespace)


class LiveViewer:
    """Subscriptions for every cell (namespace -> its CellLog), spun on a thread of its own until `close()`."""

    def __init__(self, stream, namespaces: list[str], remaps: dict[str, str] | None = None, topics=DEFAULT_TOPICS,
                 silence_s: float = SILENCE_S, domain_id: int | None = None, say=print) -> None:
        self.say, self.silence_s = say, silence_s
        self.coverage = TopicCoverage()
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = Node("grasp_cell_viewer", context=self.context)
        self.cells = {names.cell_label(ns) if ns else "": CellLog(stream, names.cell_label(ns) if ns else "")
                      for ns in namespaces}
        self.topics = [t for t in topics if MESSAGE_TYPES[t] is not None]
        if TFMessage is None:
            say("tf2_msgs is not importable here: no /tf frames (make builds it)")
        self._lock = threading.Lock()  # the timer and the subscriptions share the logs
        for ns, (label, log) in zip(namespaces, self.cells.items()):
            for topic in self.topics:
                qos = latched_qos() if topic in names.LATCHED_TOPICS else event_qos() if topic == names.OUTCOME \
                    else stream_qos()
                self.node.create_subscription(MESSAGE_TYPES[topic], resolved(topic, ns, remaps or {}),
                                              lambda msg, t=topic, c=label, g=log: self._on(c, g, t, msg), qos)
        # a latched topic speaks once: only the streams can fall silent
        self._streams = set(self.topics) - set(OPTIONAL_TOPICS) - names.LATCHED_TOPICS
        self._started = self.node.get_clock().now()
        self._reported_missing = False
        self.node.create_timer(2.0, self._watch)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, name="viewer", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except ExternalShutdownException:
            pass

    def _on(self, cell: str, log: CellLog, topic: str, msg) -> None:
        with self._lock:
            try:
                log.on_message(topic, msg)
            except (ValueError, KeyError, TypeError) as error:
                if self.coverage.rejected(cell, topic, str(error)):
                    self.say(f"{cell + ': ' if cell else ''}skipping bad /{topic}: {error}")
                return
            self.coverage.logged(cell, topic)

    def _watch(self) -> None:
        with self._lock:
            waited = (self.node.get_clock().now() - self._started).nanoseconds * 1e-9
            if not self._reported_missing and waited > FIRST_REPORT_S:
                self._reported_missing = True
                for line in missing_lines(self.coverage.missing(self.cells, self.topics)):
                    self.say(line + f" after {waited:.0f} s (still listening)")
            for cell, topic, silent in self.coverage.newly_silent(self.silence_s, self._streams):
                self.say(f"{cell + ': ' if cell else ''}/{topic} silent for {silent:.0f} s (has the cell stopped?); "
                         "still listening")

    def messages(self) -> dict[str, int]:
        """'cell/topic' -> messages logged."""
        with self._lock:
            return {"/".join(filter(None, key)): n for key, n in sorted(self.coverage.counts.items())}

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=2.0)
        self._thread.join(timeout=5.0)
        self.node.destroy_node()
        if self.context.ok():
            rclpy.shutdown(context=self.context)
