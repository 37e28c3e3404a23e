"""`grasp_cell record`: a rosbag2 bag (MCAP or sqlite3) of the cell's topics, via `rosbags`.

Messages are taken in serialized (CDR) form and stored byte for byte as published, with
the publisher's QoS in metadata.yaml. Ctrl-C / SIGTERM stop cleanly: the bag is closed and
its metadata written, nothing received is lost. A write that fails (a full disk) stops the recording with an error
naming the bag (`failure`): the MCAP file keeps every chunk completed before it, which a reader reads in
sequence (the file has no summary then), and the recorder goes on without writing.
"""

from __future__ import annotations

import importlib
import os
import signal
import sys
import threading
import time
from pathlib import Path

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, TypesysError, get_types_from_msg, get_typestore

from cell_contract import names

# the cell's names as a cell in the root namespace publishes them
TF_TOPICS = tuple(names.absolute(name) for name in (names.TF, names.TF_STATIC, names.ROBOT_DESCRIPTION))
DEFAULT_TOPICS = tuple(names.absolute(name) for name in (
    names.CLOCK, names.COLOR_IMAGE, names.DEPTH_IMAGE, names.COLOR_CAMERA_INFO, names.DEPTH_CAMERA_INFO,
    names.CAMERA_POSE, names.JOINT_STATES, names.SCENE, names.GRASP_COMMAND, names.PUSH_COMMAND, names.OUTCOME,
    names.ACTION_OUTCOME, names.TARGET_SHAPE, names.HEIGHTMAP_COLOR, names.HEIGHTMAP_DEPTH, names.HEIGHTMAP_METADATA, names.POLICY_METRICS,
)) + TF_TOPICS
# --compressed: image_transport's compressed camera images instead of the raw ones (the heightmaps stay raw)
COMPRESSED_INSTEAD = {names.absolute(names.COLOR_IMAGE): names.absolute(names.COLOR_IMAGE_COMPRESSED),
                      names.absolute(names.DEPTH_IMAGE): names.absolute(names.DEPTH_IMAGE_COMPRESSED)}
COMPRESSED_TOPICS = tuple(COMPRESSED_INSTEAD.get(topic, topic) for topic in DEFAULT_TOPICS)


def layout_topics(camera_layout: str = "cell", topics=DEFAULT_TOPICS) -> tuple[str, ...]:
    """`topics` with the camera's under `camera_layout`'s names (names.CAMERA_LAYOUTS)."""
    instead = {names.absolute(cell): names.absolute(other)
               for cell, other in zip(names.CAMERA_LAYOUTS["cell"], names.CAMERA_LAYOUTS[camera_layout])}
    return tuple(instead.get(topic, topic) for topic in topics)


STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
REPO = Path(__file__).resolve().parents[2]


def interface_definition(type_name: str) -> Path | None:
    """The .msg file of a type the typestore lacks (the cell's own grasp_cell_interfaces): where the build
    installed it (an ament prefix, or the virtual environment's share/), else the checkout's interfaces/."""
    package, _, name = type_name.split("/")
    prefixes = [*filter(None, os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)), sys.prefix]
    candidates = [Path(prefix) / "share" / package / "msg" / f"{name}.msg" for prefix in prefixes]
    candidates.append(REPO / "interfaces" / package / "msg" / f"{name}.msg")
    return next((path for path in candidates if path.is_file()), None)


def known_type(type_name: str) -> str | None:
    """None once TYPESTORE knows `type_name` (registering its .msg if need be), else why it does not: a bag's
    connection carries the definition, so that any reader decodes the messages without the package."""
    if type_name in TYPESTORE.fielddefs:
        return None
    path = interface_definition(type_name)
    if path is None:
        return f"no {type_name} definition (.msg) found in an ament prefix, {sys.prefix}/share or interfaces/"
    try:
        TYPESTORE.register(get_types_from_msg(path.read_text(), type_name))
    except (OSError, TypesysError) as error:
        return f"{path} does not parse: {error}"
    return None


def contract_type(topic: str) -> str | None:
    """The cell's type of `topic` (absolute, or the root-namespace form of a relative name)."""
    return names.TOPIC_TYPES.get(topic) or names.TOPIC_TYPES.get(topic[1:] if topic.startswith("/") else None)


def contract_latched(topic: str) -> bool:
    return topic in names.LATCHED_TOPICS or topic.lstrip("/") in names.LATCHED_TOPICS


def message_class(type_name: str):
    """'sensor_msgs/msg/Image' -> sensor_msgs.msg.Image."""
    package, _, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


def _bag_qos(profile: QoSProfile) -> Qos:
    infinite = QosTime(sec=0x7FFFFFFF, nsec=0xFFFFFFFF)
    return Qos(
        history=QosHistory(int(profile.history)), depth=int(profile.depth),
        reliability=QosReliability(int(profile.reliability)), durability=QosDurability(int(profile.durability)),
        deadline=infinite, lifespan=infinite, liveliness=QosLiveliness(int(profile.liveliness)),
        liveliness_lease_duration=infinite, avoid_ros_namespace_conventions=False,
    )


class BagRecorder:
    """Subscribes (raw) to each topic as soon as it has a publisher, and writes every message."""

    def __init__(self, output: Path, storage: str = "mcap", topics=DEFAULT_TOPICS, domain_id: int | None = None):
        output = Path(output)
        if output.exists():
            raise FileExistsError(f"{output} exists; refusing to overwrite a bag")
        if storage not in STORAGES:
            raise ValueError(f"storage must be one of {tuple(STORAGES)}")
        self.output = output
        self.topics = list(topics)
        self.counts = {topic: 0 for topic in self.topics}
        self._writer = Writer(output, version=9, storage_plugin=STORAGES[storage])
        self._writer.open()
        self._connections = {}
        self._lock = threading.Lock()
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("grasp_cell_recorder", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._subscribed: set[str] = set()
        self.unavailable: dict[str, str] = {}  # topic -> why it is not recorded
        self.failure: OSError | None = None  # the write that stopped the recording
        # The cell's own topics are subscribed at once (their types and durability are the
        # contract's), so nothing published before discovery of the graph settles is missed;
        # any other topic is subscribed as soon as it has a publisher to take its type from.
        for topic in self.topics:
            if contract_type(topic):
                self._subscribe(topic, contract_type(topic), contract_latched(topic))
        self.node.create_timer(0.2, self._subscribe_new_topics)

    def _subscribe(self, topic: str, type_name: str, latched: bool) -> None:
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1 if latched else 100,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
        try:
            msg_type = message_class(type_name)
            problem = known_type(type_name)
        except (ImportError, AttributeError) as error:  # e.g. tf2_msgs missing from a pip install
            msg_type, problem = None, f"{type_name} is not importable ({error})"
        if problem is not None:
            self._subscribed.add(topic)
            self.unavailable[topic] = problem
            self.node.get_logger().warn(f"not recording {topic}: {problem}")
            return
        self.node.create_subscription(msg_type, topic,
                                      lambda data, t=topic, n=type_name: self._write(t, n, data), qos, raw=True)
        self._subscribed.add(topic)

    def _subscribe_new_topics(self) -> None:
        graph = dict(self.node.get_topic_names_and_types())
        for topic in self.topics:
            if topic in self._subscribed or topic not in graph:
                continue
            publishers = self.node.get_publishers_info_by_topic(topic)
            if publishers:
                latched = publishers[0].qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                self._subscribe(topic, graph[topic][0], latched)

    def _connection(self, topic: str, type_name: str):
        """The bag connection of `topic`, created at its first message with the publisher's QoS."""
        if topic not in self._connections:
            publishers = self.node.get_publishers_info_by_topic(topic)
            offered = [_bag_qos(p.qos_profile) for p in publishers[:1]]
            self._connections[topic] = self._writer.add_connection(
                topic, type_name, typestore=TYPESTORE, offered_qos_profiles=offered)
        return self._connections[topic]

    def _write(self, topic: str, type_name: str, data: bytes) -> None:
        with self._lock:
            if self._writer is None:
                return
            try:
                self._writer.write(self._connection(topic, type_name), time.time_ns(), data)
            except OSError as error:
                self._stop_writing(error)
                return
            self.counts[topic] += 1

    def _stop_writing(self, error: OSError, close: bool = True) -> None:
        """The bag takes no more messages after a failed write; what it holds is kept (see the module docstring)."""
        self.failure = error
        self.node.get_logger().error(
            f"bag {self.output}: write failed after {sum(self.counts.values())} messages ({error}): recording "
            "stopped; the bag holds the chunks completed before")
        if close:
            try:
                self._writer.close()  # its last chunk and summary, should the space be back
            except OSError:
                pass
        self._writer = None

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> dict[str, int]:
        """Drain what DDS already delivered, then close the bag (metadata.yaml written)."""
        for _ in range(20):
            self.executor.spin_once(timeout_sec=0.01)
        with self._lock:
            if self._writer is not None:
                try:
                    self._writer.close()
                except OSError as error:
                    self._stop_writing(error, close=False)
                self._writer = None
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)
        return dict(self.counts)


def add_arguments(parser) -> None:
    parser.add_argument("-o", "--output", default=None, help="bag directory (default: bag-<timestamp>)")
    parser.add_argument("--storage", default="mcap", choices=("mcap", "sqlite3"),
                        help="rosbag2 storage (default mcap)")
    parser.add_argument("--topics", nargs="*", help="topics to record (default: camera, heightmaps, commands, "
                        "outcomes (DiagnosticArray and typed), joint states, scene, metrics, clock, tf, robot description)")
    parser.add_argument("--compressed", action="store_true", help="record the camera's compressed images "
                        "(camera/color/image_raw/compressed, camera/depth/image_raw/compressedDepth) instead of the raw ones")
    parser.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    parser.add_argument("--domain-id", type=int, help="DDS domain of the cell (default: ROS_DOMAIN_ID)")


def main(args) -> int:
    output = args.output or time.strftime("bag-%Y%m%d-%H%M%S")
    args.output = output
    default = COMPRESSED_TOPICS if args.compressed else DEFAULT_TOPICS
    recorder = BagRecorder(Path(output), args.storage, args.topics or default, args.domain_id)
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    deadline = time.monotonic() + args.duration if args.duration else None
    print(f"recording {len(recorder.topics)} topics to {args.output} ({args.storage}); Ctrl-C to stop", flush=True)
    while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
        recorder.spin_for(0.2)
    counts = recorder.close()
    print(f"closed {args.output}: " + ", ".join(f"{t} {n}" for t, n in counts.items() if n), flush=True)
    if recorder.failure is not None:
        print(f"the recording stopped early: {recorder.failure}", flush=True)
        return 1
    return 0
