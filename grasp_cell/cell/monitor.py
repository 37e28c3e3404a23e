"""Watch a running cell's outcomes from the outside, as any DDS participant would."""

from __future__ import annotations

import time
from collections import deque

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor

from cell_contract import names
from cell_contract.outcome import from_status
from cell_contract.qos import EVENT_QUEUE_DEPTH, stream_qos
from cell_contract.sim_time import to_nanoseconds


class OutcomeMonitor:
    """Counts executed grasp attempts, their successes, pushes and scene resets on /grasp_cell/outcome."""

    def __init__(self, domain_id: int, window: int = 50):
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("grasp_cell_monitor", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.recent = deque(maxlen=window)
        self.grasps = self.successes = self.pushes = self.rejected = self.scene_resets = 0
        self.outcomes = []
        self.node.create_subscription(DiagnosticArray, names.OUTCOME, self._on_outcome, stream_qos(EVENT_QUEUE_DEPTH))

    def _on_outcome(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            try:
                outcome = from_status(status, to_nanoseconds(msg.header.stamp))
            except ValueError:
                continue
            self.outcomes.append(outcome)
            if not outcome.executed:
                self.rejected += 1
                continue
            self.scene_resets += outcome.scene_reset
            if outcome.primitive == "push":
                self.pushes += 1
            else:
                self.grasps += 1
                self.successes += outcome.success
                self.recent.append(1.0 if outcome.success else 0.0)

    @property
    def recent_success(self) -> float:
        return sum(self.recent) / len(self.recent) if self.recent else 0.0

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=min(0.1, max(0.0, deadline - time.monotonic())))

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)
