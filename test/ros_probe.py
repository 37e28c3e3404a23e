"""A test-side ROS participant: subscribe like a user would, collect messages, publish."""

from __future__ import annotations

import time
from collections import defaultdict
from pathlib import Path

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rcl_interfaces.srv import GetParameters

from cell_contract.listeners import ListenerGate
from cell_contract.qos import latched_qos, stream_qos


class RosProbe:
    def __init__(self, name: str = "test_probe"):
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.messages: dict[str, list] = defaultdict(list)

    def subscribe(self, topic: str, msg_type, latched: bool = False, depth: int = 50):
        qos = latched_qos() if latched else stream_qos(depth)
        self.node.create_subscription(msg_type, topic, lambda m, t=topic: self.messages[t].append(m), qos)

    def publisher(self, topic: str, msg_type, latched: bool = False):
        return self.node.create_publisher(msg_type, topic, latched_qos() if latched else stream_qos(20))

    def spin(self, seconds: float) -> None:
        self.wait_for(lambda: False, seconds)

    def wait_for(self, predicate, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            if predicate():
                return True
            # never past the deadline: an idle spin_once blocks for its whole timeout
            self.executor.spin_once(timeout_sec=min(0.05, left))
        return bool(predicate())

    def wait_for_messages(self, topic: str, count: int = 1, timeout: float = 30.0) -> list:
        self.wait_for(lambda: len(self.messages[topic]) >= count, timeout)
        return self.messages[topic]

    def wait_for_subscribers(self, publisher, timeout: float = 20.0) -> bool:
        """Until the publisher may speak: a subscriber, matched long enough to have matched back (what is
        published to a reader that has not is lost: cell_contract.listeners)."""
        gate = ListenerGate(self.node)
        return self.wait_for(lambda: gate.ready(publisher), timeout)

    def barrier(self, node_name: str, timeout: float = 30.0, log: Path | None = None):
        """A callable that returns once `node_name` has answered a parameter call made after everything
        published so far. A node spinning one single-threaded executor takes its ready subscription messages
        before it serves a ready service in the same cycle, so after the call returns the node is at most
        one round behind: a publisher paced by it never overruns the node's readers. (wait_for_all_acked
        cannot pace: Fast DDS acknowledges on its 3 s heartbeat.) `log`: the node's log, whose tail a failure shows."""
        client = self.node.create_client(GetParameters, f"/{node_name}/get_parameters")
        assert client.wait_for_service(timeout_sec=timeout), f"{node_name} offers no parameter service"

        def wait() -> None:
            future = client.call_async(GetParameters.Request(names=["use_sim_time"]))
            if not self.wait_for(future.done, timeout):
                raise AssertionError(f"{node_name} stopped answering: {log.read_text()[-2000:] if log else ''}")

        return wait

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)
