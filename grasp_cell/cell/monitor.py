"""Watch a running cell's outcomes from the outside, as any DDS participant would."""

from __future__ import annotations

import time
from collections import deque

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor

from cell_contract import names
from cell_contract.outcome import from_status
from cell_contract.qos import EVENT_QUEUE_DEPTH, event_qos, latched_qos, stream_qos
from cell_contract.sim_time import to_nanoseconds

GAPS_KEPT = 3


class OutcomeMonitor:
    """Counts executed grasp attempts, their successes, pushes and scene resets on /grasp_cell/outcome, or on
    each of a fleet's `namespaces` (then also per cell: `cell_grasps`, and `cells[i]` beside `outcomes[i]`)."""

    def __init__(self, domain_id: int | None, window: int = 50, namespaces=("",)):
        self.context = Context()
        if domain_id is None:
            rclpy.init(context=self.context)
        else:
            rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("grasp_cell_monitor", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.recent = deque(maxlen=window)
        self.grasps = self.successes = self.pushes = self.rejected = self.scene_resets = 0
        self.outcomes = []
        self.arrivals: list[float] = []  # time.monotonic() when each outcome came in (pauses.longest_silences)
        self.cells: list[str] = []  # the cell of each outcome ('' for a single cell)
        self.cell_grasps = {names.cell_label(ns) if ns else "": 0 for ns in namespaces}
        for ns in namespaces:
            label = names.cell_label(ns) if ns else ""
            topic = names.absolute(names.OUTCOME, ns) if ns else names.OUTCOME
            # transient local: a restarted cell's first outcomes still arrive when this reader matches late
            self.node.create_subscription(DiagnosticArray, topic, lambda m, c=label: self._on_outcome(m, c),
                                          event_qos())
            if ns:  # a fleet's learner reports its replay ratio and backlog with every cell's metrics
                self.node.create_subscription(DiagnosticArray, names.absolute(names.POLICY_METRICS, ns),
                                              self._on_metrics, stream_qos())
                self.node.create_subscription(DiagnosticArray, f"{names.namespace_of(ns)}/heightmap_node/status",
                                              lambda m, c=label: self._on_heightmap_status(m, c), latched_qos())
                for command in (names.GRASP_COMMAND, names.PUSH_COMMAND):
                    self.node.create_subscription(PoseStamped, names.absolute(command, ns),
                                                  lambda m, c=label: self._on_command(c), stream_qos(EVENT_QUEUE_DEPTH))
        self._learner: dict[str, str] = {}
        self.learner_attempts: dict[str, int] = {}  # per cell, the grasp attempts the fleet learner has recorded
        self.cell_commands = dict.fromkeys(self.cell_grasps, 0)
        self.heightmap_frames: dict[str, int] = {}  # per cell, from its heightmap node's own count
        self._frames_base: dict[str, tuple[int, int]] = {}
        # per cell: a command came after the last outcome (counts cannot tell: the first command of a learner
        # that starts after this monitor can be published before the monitor matched its publisher)
        self._commanded: dict[str, bool] = dict.fromkeys(self.cell_grasps, False)
        # the longest silences between two commands of a cell (a partition or a hung node shows here)
        self.command_gaps: dict[str, list[dict]] = {}
        self._last_command: dict[str, float] = {}

    def _on_heightmap_status(self, msg: DiagnosticArray, cell: str) -> None:
        for status in msg.status:
            for kv in status.values:
                if kv.key == "frames_processed" and kv.value.isdigit():
                    # a restarted heightmap node counts from 0 again: add what the previous one had made
                    base, last = self._frames_base.get(cell, (0, 0))
                    value = int(kv.value)
                    if value < last:
                        base += last
                    self._frames_base[cell] = (base, value)
                    self.heightmap_frames[cell] = base + value

    def _on_command(self, cell: str) -> None:
        self.cell_commands[cell] += 1
        self._commanded[cell] = True
        now = time.time()
        last = self._last_command.get(cell)
        self._last_command[cell] = now
        if last is not None:
            gaps = self.command_gaps.setdefault(cell, [])
            gaps.append({"gap_s": round(now - last, 2), "from_wall": round(last, 2), "to_wall": round(now, 2)})
            gaps.sort(key=lambda gap: -gap["gap_s"])
            del gaps[GAPS_KEPT:]

    def forget_in_flight(self, cell: str) -> None:
        """The cell was killed: its command in flight will never see an outcome."""
        self._commanded[cell] = False

    def in_flight(self, cell: str) -> bool:
        """A fleet cell executes a command now (a command heard since its last outcome)."""
        return self._commanded.get(cell, False)

    def _on_metrics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            self._learner.update({key[len("learner_"):]: value for key, value in values.items()
                                  if key.startswith("learner_")})
            if values.get("cell") and values.get("attempt", "").isdigit():
                cell = values["cell"]
                self.learner_attempts[cell] = max(self.learner_attempts.get(cell, 0), int(values["attempt"]))

    def learner_stats(self) -> dict[str, str]:
        """The fleet learner's last reported counters (replay ratio, backlog, updates), as strings."""
        return dict(self._learner)

    def _on_outcome(self, msg: DiagnosticArray, cell: str = "") -> None:
        for status in msg.status:
            try:
                outcome = from_status(status, to_nanoseconds(msg.header.stamp))
            except ValueError:
                continue
            self.outcomes.append(outcome)
            self.arrivals.append(time.monotonic())
            self.cells.append(cell)
            self._commanded[cell] = False
            if not outcome.executed:
                self.rejected += 1
                continue
            self.scene_resets += outcome.scene_reset
            if outcome.primitive == "push":
                self.pushes += 1
            else:
                self.grasps += 1
                self.cell_grasps[cell] = self.cell_grasps.get(cell, 0) + 1
                self.successes += outcome.success
                self.recent.append(1.0 if outcome.success else 0.0)

    @property
    def recent_success(self) -> float:
        return sum(self.recent) / len(self.recent) if self.recent else 0.0

    def spin_for(self, seconds: float) -> None:
        self.spin_until(seconds, lambda: False)

    def spin_until(self, seconds: float, done) -> bool:
        """Spin one callback at a time for up to `seconds`, stopping as soon as `done()` holds: a command and its
        outcome handled in the same spin would hide that the cell was busy in between."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            if done():
                return True
            self.executor.spin_once(timeout_sec=min(0.1, max(0.0, deadline - time.monotonic())))
        return done()

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)
