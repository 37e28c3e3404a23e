"""policy_node: online DQN push/grasp over DDS (see msgs_doc/policy_node.md).

The loop (policy_node.loop, ROS-free): heightmap pair s -> decide -> command -> outcome -> the first
heightmap pair stamped at or after the outcome (s') -> decide on s' and send that command at once (the
sim executes it while we train) -> learn from (s, a, r, s') -> repeat. This module only translates
messages, keeps the run directory and watches the clock.

A fleet (`cells` set: a count or a list of namespaces): one `CellPort` per cell (its namespace's topics, its
own `CellLoop`), one shared agent and replay memory. Decisions of the cells waiting at the same time are made
in one batched forward pass (a guard condition runs it once the callbacks already due have noted their
states); training runs on the learner thread (policy_node.learner) at `updates_per_attempt`, so no cell
waits on it. Without `cells` the node serves the one cell of its own namespace, as it always has.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import MapMetaData
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.publisher import Publisher
from sensor_msgs.msg import Image
from std_msgs.msg import String
from std_srvs.srv import Trigger

from cell_contract import names
from cell_contract.grid import HeightmapGrid
from cell_contract.images import ImageFormatError, color_to_rgb, image_to_numpy, numpy_to_image
from cell_contract.listeners import ListenerGate
from cell_contract.messages import grid_from_metadata, pose_stamped
from cell_contract.node_main import run_node
from cell_contract.outcome import from_status
from cell_contract.pairing import StampPairer
from cell_contract.params import check_choice, declare, declare_workspace
from cell_contract.qos import EVENT_QUEUE_DEPTH, latched_qos, stream_qos
from cell_contract.sim_time import to_nanoseconds, to_time_msg

from . import parameters as table
from .agent import CheckpointError, DQNAgent, EpsilonSchedule, shipped_model
from .attempt_log import FleetRecord, RunRecord, metrics_values
from .conditioning import Conditioning
from .learner import Learner
from .loop import (COUNTERS, DONE, WAIT_DECISION, WAIT_NEXT_STATE, WAIT_OUTCOME, WAIT_SIM, WAIT_STATE, CellLoop,
                   OnlineLoop, Pending, Step)
from .state import Observation
from .visual import q_map_picture

MAX_PENDING_IMAGES = 8  # unpaired heightmap images kept per topic
COMMAND_WAIT_WARN_S = 5.0  # a command held back this long (no sim listens yet) is logged with who does listen
SIM_GONE_AFTER_S = 1.0  # fleet: a command topic without its sim this long = the cell went away mid-primitive


class CellPort:
    """One cell as the policy sees it: its topics (relative, or under its namespace in a fleet), its loop state."""

    def __init__(self, node: PolicyNode, namespace: str, grid: HeightmapGrid, max_attempts: int) -> None:
        self.namespace = namespace
        self.label = names.cell_label(namespace) if namespace else ""
        self.cell = CellLoop(grid, max_attempts=max_attempts)
        self.pairs = StampPairer(MAX_PENDING_IMAGES)
        self.last_loss, self.last_stats = math.nan, None
        self.last_reset_request = 0.0
        self.reset_future = None
        self.sim_missing_since: float | None = None
        self.sim_endpoints: frozenset = frozenset()  # the sim's command subscriptions when the command went out
        self.last_sim_check = 0.0
        topic = self.topic
        stream, event = stream_qos(), stream_qos(EVENT_QUEUE_DEPTH)
        self.grasp_pub = node.create_publisher(PoseStamped, topic(names.GRASP_COMMAND), event)
        self.push_pub = node.create_publisher(PoseStamped, topic(names.PUSH_COMMAND), event)
        self.metrics_pub = node.create_publisher(DiagnosticArray, topic(names.POLICY_METRICS), stream)
        self.q_map_pub = node.create_publisher(Image, topic(names.Q_MAP), stream)
        node.create_subscription(Image, topic(names.HEIGHTMAP_COLOR), lambda m: node._on_image(self, "color", m), stream)
        node.create_subscription(Image, topic(names.HEIGHTMAP_DEPTH), lambda m: node._on_image(self, "depth", m), stream)
        node.create_subscription(MapMetaData, topic(names.HEIGHTMAP_METADATA), lambda m: node._on_metadata(self, m),
                                 latched_qos())
        node.create_subscription(DiagnosticArray, topic(names.OUTCOME), lambda m: node._on_outcome(self, m), event)
        node.create_subscription(String, topic(names.TARGET_SHAPE), node.conditioning.on_target_topic, latched_qos())
        self.reset_client = node.create_client(Trigger, topic(names.RESET_SCENE_SERVICE))

    def command_publisher(self) -> Publisher:
        """The publisher of the pending command's primitive (grasp or push)."""
        return self.grasp_pub if self.cell.pending.decision.primitive == "grasp" else self.push_pub

    def topic(self, name: str) -> str:
        return names.absolute(name, self.namespace) if self.namespace else name

    def where(self, name: str) -> str:
        """A topic as log lines name it."""
        return self.topic(name) if self.namespace else "/" + name


class PolicyNode(Node):
    """DQN push/grasp policy, trained online from the cell's outcomes."""

    def __init__(self) -> None:
        super().__init__("policy_node")
        for row in table.NODE_PARAMETERS:
            declare(self, *row)
        workspace = declare_workspace(self, "the grid until /heightmap/metadata arrives")
        declare(self, *table.RESOLUTION)
        for row in table.AGENT_PARAMETERS + (table.AVOID_REPEATS,):
            declare(self, *row)
        self.run_dir = Path(self._p("run_dir")).expanduser()
        self.checkpoint_dir = self.run_dir / "checkpoints"  # RunRecord's
        self.declare_parameter("cells", "", ParameterDescriptor(
            description=table.CELLS_DESCRIPTION, read_only=True, dynamic_typing=True))
        for row in table.FLEET_PARAMETERS:
            declare(self, *row)
        try:
            namespaces = names.cell_namespaces(self._p("cells") or [])
        except (TypeError, ValueError) as error:
            raise SystemExit(f"policy_node: bad cells parameter: {error}") from None
        self.fleet = bool(namespaces)
        self.agent, extra = self._make_agent()
        self.agent.eval_mode = bool(self._p("eval"))
        self.loop = OnlineLoop(self.agent, avoid_repeats=bool(self._p("avoid_repeats")), defer_decisions=self.fleet)
        self.conditioning = Conditioning(self, self.agent.config.use_target_mask)
        if self._p("hindsight"):
            self.loop.relabel = self.conditioning.relabel
        grid = HeightmapGrid(workspace, self._p("resolution"))
        self.ports = [CellPort(self, ns, grid, self._p("max_attempts")) for ns in (namespaces or [""])]
        self.learner = None
        if self.fleet:
            self.agent.start_acting_copy()
            self.record = FleetRecord(self.run_dir, self.agent, self._p("metrics_block"), self._p("algo_name"),
                                      resumed_extra=extra or None, log=self._log)
            for port in self.ports:
                resumed = self.record.cell_counts(port.label)
                port.cell.counts.update({k: int(resumed.get(k, 0)) for k in COUNTERS})
                port.cell.actions = int(resumed.get("actions", 0))
            self._by_label = {port.label: port for port in self.ports}
            self.learner = Learner(self.loop, self._p("updates_per_attempt"), self._on_learnt,
                                   max_backlog=self._p("learner_backlog"), log=self._log)
            self._decide_guard = self.create_guard_condition(self._decide_waiting)
        else:
            self.cell = self.ports[0].cell
            self.cell.counts.update({k: int(extra.get(k, 0)) for k in COUNTERS})
            self.cell.actions = int(extra.get("actions", 0))
            self.run = RunRecord(self.run_dir, self.agent, self.cell, self._p("metrics_block"), self._p("algo_name"),
                                 resumed=bool(extra), log=self._log)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        self.listeners = ListenerGate(self)
        self.create_timer(0.25, self._watchdog)
        attempts = self.record.attempts_total if self.fleet else self.cell.counts["attempts"]
        serving = f"{len(self.ports)} cells ({', '.join(p.namespace for p in self.ports)}), " if self.fleet else ""
        self.get_logger().info(
            f"policy ready: {serving}replay {self.agent.config.replay}, {'eval' if self.agent.eval_mode else 'train'}, "
            f"device {self.agent.device}, {attempts} attempts so far, run_dir {self.run_dir}")
        self.conditioning.describe()

    # --- parameters ------------------------------------------------------------------------
    def _p(self, name: str):
        return self.get_parameter(name).value

    def _make_agent(self) -> tuple[DQNAgent, dict]:
        config = table.agent_config({k: self._p(k) for k in table.AGENT_KEYS + ("identifier",)})
        source = None
        if self._p("resume") and (self.checkpoint_dir / "agent.pt").is_file():
            source = self.checkpoint_dir
        elif self._p("init_checkpoint"):
            source = shipped_model(self._p("init_checkpoint"))
        elif self._p("resume"):
            self.get_logger().warn(f"resume requested but {self.checkpoint_dir} holds no checkpoint: starting fresh")
        if source is None:
            return DQNAgent(config), {}
        try:
            agent, extra = DQNAgent.load(source, config)
        except CheckpointError as error:
            raise SystemExit(f"policy_node: cannot start from {source}: {error}") from None
        self.get_logger().info(f"loaded checkpoint {source} (step {agent.steps}, {len(agent.memory)} experiences)")
        return agent, (extra if source == self.checkpoint_dir else {})

    def _on_set_parameters(self, parameters) -> SetParametersResult:
        for param in parameters:
            reason = check_choice(param.name, param.value, table.CHOICES[param.name]) if param.name in table.CHOICES else None
            if param.name == "identifier":
                reason = self.conditioning.swap_identifier(str(param.value))
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _after_set_parameters(self, parameters) -> None:
        values = {p.name: p.value for p in parameters}
        if "lr" in values:
            for group in self.agent.optimizer.param_groups:
                group["lr"] = float(values["lr"])
        if any(k in values for k in table.EPSILON_KEYS):
            self.agent.epsilon = EpsilonSchedule(*(float(self._p(k)) for k in table.EPSILON_KEYS))
        if "eval" in values:
            self.agent.eval_mode = bool(values["eval"])
        if "max_attempts" in values:
            for port in self.ports:
                port.cell.max_attempts = int(values["max_attempts"])
        if "updates_per_attempt" in values and self.learner is not None:
            self.learner.ratio = float(values["updates_per_attempt"])
        if "target_shape" in values or "identifier" in values:
            self.conditioning.describe()

    # --- inputs ----------------------------------------------------------------------------
    def _on_metadata(self, port: CellPort, msg: MapMetaData) -> None:
        try:
            grid = grid_from_metadata(msg, port.cell.grid.workspace.z_max)
        except (ValueError, TypeError) as error:
            self.get_logger().warn(f"ignoring unusable {port.where(names.HEIGHTMAP_METADATA)}: {error}",
                                   throttle_duration_sec=5.0)
            return
        old = port.cell.grid
        reason = self.loop.new_grid(port.cell, grid)
        if reason:
            self.get_logger().warn(f"ignoring {port.where(names.HEIGHTMAP_METADATA)}: {reason}", throttle_duration_sec=5.0)
            return
        if grid.shape != old.shape:
            port.pairs.clear()  # validated against the old grid: forget them
        if grid != old:
            ws = grid.workspace
            self.get_logger().info(f"{port.label + ' ' if port.label else ''}heightmap grid: {grid.height}x{grid.width} "
                                   f"at {grid.resolution:.4g} m from ({ws.x_min:.3f}, {ws.y_min:.3f})")
        self._after_loop(port)

    def _on_image(self, port: CellPort, kind: str, msg: Image) -> None:
        stamp = to_nanoseconds(msg.header.stamp)
        pair = port.pairs.offer(kind, stamp, msg)
        if pair is not None:
            observation = self._observation(port, *pair, stamp)
            if observation is None:
                return
            if self.fleet and self.loop.clock_went_back(port.cell, observation):
                self._cell_restarted(port, observation)
                return
            self._handle(port, self.loop.on_state(port.cell, observation, self.conditioning.target()))

    def _cell_restarted(self, port: CellPort, observation: Observation) -> None:
        """Fleet: the cell came back (its clock started again) with a command of its old life in flight."""
        cell = port.cell
        cell.latest = observation
        self.get_logger().warn(f"{port.label}: the cell restarted during a {cell.pending.decision.primitive}: "
                               "acting on its first heightmap")
        if cell.phase == WAIT_NEXT_STATE:
            step = self.loop.state_lost(cell, self.conditioning.target())
            self._handle(port, step)
            if cell.phase == WAIT_STATE and cell.pending is None:
                self._handle(port, self.loop.act(cell, observation))
        else:
            self._handle(port, self.loop.outcome_timeout(cell))

    def _observation(self, port: CellPort, color_msg: Image, depth_msg: Image, stamp: int) -> Observation | None:
        try:
            color = color_to_rgb(image_to_numpy(color_msg), color_msg.encoding)
            if depth_msg.encoding != "32FC1":
                raise ImageFormatError(f"depth heightmap encoding {depth_msg.encoding!r}, expected 32FC1")
            observation = Observation(color.copy(), image_to_numpy(depth_msg), stamp_ns=stamp)
        except (ImageFormatError, ValueError) as error:
            self.get_logger().warn(f"dropping heightmap pair: {error}", throttle_duration_sec=5.0)
            return None
        if observation.shape != port.cell.grid.shape:
            self.get_logger().warn(f"heightmap {observation.shape} does not match the grid {port.cell.grid.shape}; "
                                   f"waiting for {port.where(names.HEIGHTMAP_METADATA)}", throttle_duration_sec=5.0)
            return None
        return self.conditioning.condition(observation)

    def _on_outcome(self, port: CellPort, msg: DiagnosticArray) -> None:
        stamp = to_nanoseconds(msg.header.stamp)
        for status in msg.status:
            try:
                outcome = from_status(status, stamp)
            except ValueError as error:
                self.get_logger().warn(f"ignoring malformed outcome: {error}", throttle_duration_sec=5.0)
                continue
            self.conditioning.on_outcome_target(outcome.target_shape)
            step, warning = self.loop.on_outcome(port.cell, outcome, self.conditioning.target())
            if warning:
                self.get_logger().warn(f"{port.label + ': ' if port.label else ''}{warning}", throttle_duration_sec=5.0)
            self._handle(port, step)

    # --- the loop's results ----------------------------------------------------------------
    def _handle(self, port: CellPort, result: Pending | Step | None) -> None:
        """Send a new command; for a completed step first send the next one, then learn and record."""
        if isinstance(result, Pending):
            self._dispatch(port, result)
        elif isinstance(result, Step):
            if result.next_pending is not None:
                self._dispatch(port, result.next_pending)  # the sim starts on it while we train below
            if self.fleet:
                if port.cell.awaiting is not result:  # else it goes to the learner with its s' decision
                    self.learner.submit(port.label, result)
            else:
                stats = self.loop.learn(result)
                if stats is not None:
                    port.last_stats, port.last_loss = stats, stats.loss
                self._record(port, result)
        self._after_loop(port)

    def _after_loop(self, port: CellPort) -> None:
        """Fleet: learn the steps whose deferred decision was dropped; batch the decisions now due."""
        if not self.fleet:
            return
        while port.cell.stranded:
            self.learner.submit(port.label, port.cell.stranded.pop(0))
        if port.cell.phase == WAIT_DECISION:
            self._decide_guard.trigger()

    def _decide_waiting(self) -> None:
        """Fleet: one forward pass for every cell waiting on a decision, then each cell's command."""
        ports = [port for port in self.ports if self.loop.waiting([port.cell])]
        if not ports:
            return
        decisions = self.agent.decide_many([p.cell.wanted for p in ports], [p.cell.avoid for p in ports])
        for port, decision in zip(ports, decisions):
            pending, step = self.loop.decided(port.cell, decision)
            if pending is not None:
                self._dispatch(port, pending)
            if step is not None:
                self.learner.submit(port.label, step)

    def _on_learnt(self, label: str, step: Step) -> None:
        """Fleet, on the learner thread: the step's row, the cell's metrics, checkpoints."""
        port = self._by_label[label]
        if step.stats is not None and not math.isnan(step.stats.loss):
            port.last_stats, port.last_loss = step.stats, step.stats.loss
        self.record.record(label, step, port.cell.counts, f"{time.time():.3f}")
        mask = step.pending.state.mask
        if rclpy.ok():  # the steps learnt during shutdown have no one to tell
            self._publish_metrics(port, step, int(mask.sum()) if mask is not None else -1)
        self.record.after_attempt(step, self._p("checkpoint_every"))

    def _dispatch(self, port: CellPort, pending: Pending) -> None:
        self._send(port)
        self._publish_q_map(port, pending)

    def _send(self, port: CellPort) -> None:
        """Publish the pending command once the sim listens (a command nobody hears is lost)."""
        pending = port.cell.pending
        publisher = port.command_publisher()
        # a fleet's cells may have more listeners than their sim (a runner's monitor): wait for the sim itself
        sim = names.SIM_NODE if self.fleet else None
        if not self.listeners.ready(publisher, self._p("command_listeners"), sim):
            if port.cell.waited() > COMMAND_WAIT_WARN_S:  # the watchdog retries; say why a cell stands still
                heard_by = sorted(self.listeners.nodes(publisher).values())
                self.get_logger().warn(
                    f"{publisher.topic_name}: the {pending.decision.primitive} waits {port.cell.waited():.0f} s for "
                    f"{sim or str(self._p('command_listeners')) + ' listener(s)'}; listening: {heard_by or 'nobody'}",
                    throttle_duration_sec=10.0)
            return
        # stamped with the state decided on
        publisher.publish(pose_stamped(*pending.pose, stamp=to_time_msg(pending.state.stamp_ns * 1e-9)))
        self.loop.sent(port.cell)
        if self.fleet:
            port.sim_endpoints = self.listeners.endpoints(publisher, names.SIM_NODE)

    def _record(self, port: CellPort, step: Step) -> None:
        self.run.record(step, f"{time.time():.3f}")
        mask = step.pending.state.mask
        self._publish_metrics(port, step, int(mask.sum()) if mask is not None else -1)
        self.run.after_attempt(step, self._p("checkpoint_every"))

    def _log(self, text: str) -> None:
        if rclpy.ok():
            self.get_logger().info(text)
        else:  # during shutdown the ROS logger can no longer publish
            print(f"[policy_node] {text}", file=sys.stderr, flush=True)

    # --- time-outs and re-synchronisation --------------------------------------------------
    def _watchdog(self) -> None:
        for port in self.ports:
            self._watch(port)

    def _watch(self, port: CellPort) -> None:
        cell, waited = port.cell, port.cell.waited()
        prefix = f"{port.label}: " if port.label else ""
        if cell.phase == WAIT_SIM and cell.pending is not None:
            self._send(port)
        elif cell.phase == WAIT_OUTCOME and waited > self._p("outcome_timeout"):
            self.get_logger().warn(f"{prefix}no outcome for {cell.pending.decision.primitive} after {waited:.0f} s: "
                                   "re-synchronising")
            self._handle(port, self.loop.outcome_timeout(cell))
        elif cell.phase == WAIT_OUTCOME and self.fleet and self._sim_gone(port):
            self.get_logger().warn(f"{prefix}its sim left during a {cell.pending.decision.primitive}: waiting for "
                                   "the cell to come back")
            self._handle(port, self.loop.outcome_timeout(cell))
        elif cell.phase in (WAIT_OUTCOME, WAIT_NEXT_STATE) and self.fleet and self._sim_replaced(port):
            # a killed sim's subscription lingers until its DDS lease ends, and a young sim's clock may not
            # have gone back far enough to show in the stamps: the new sim's subscription shows the restart
            self.get_logger().warn(f"{prefix}a new sim joined during a {cell.pending.decision.primitive}: the "
                                   "cell restarted; acting on its first heightmap")
            cell.latest = None  # the killed sim's last frame: its scene is gone
            port.pairs.clear()
            if cell.phase == WAIT_NEXT_STATE:
                self._handle(port, self.loop.state_lost(cell, self.conditioning.target()))
            else:
                self._handle(port, self.loop.outcome_timeout(cell))
        elif cell.phase == WAIT_NEXT_STATE and waited > self._p("state_timeout"):
            self.get_logger().warn(f"{prefix}no heightmap at/after the outcome after {waited:.0f} s: learning without s'")
            self._handle(port, self.loop.state_lost(cell, self.conditioning.target()))
        elif cell.phase == DONE and not cell.finished():  # max_attempts was raised at runtime
            cell.set_phase(WAIT_STATE)
        elif cell.phase == WAIT_DECISION:
            self._decide_guard.trigger()
        elif cell.phase == WAIT_STATE:
            if cell.latest is not None and cell.pending is None and waited > 1.0:
                self._handle(port, self.loop.act(cell, cell.latest))  # e.g. after a busy rejection
            else:
                self._request_frame(port, waited)

    def _sim_gone(self, port: CellPort) -> bool:
        """The cell's sim no longer listens to its commands (it was killed) for SIM_GONE_AFTER_S (other
        listeners, such as a runner's monitor, do not count)."""
        if self.listeners.endpoints(port.command_publisher(), names.SIM_NODE):
            port.sim_missing_since = None
            return False
        now = time.monotonic()
        if port.sim_missing_since is None:
            port.sim_missing_since = now
        if now - port.sim_missing_since < SIM_GONE_AFTER_S:
            return False
        port.sim_missing_since = None
        return True

    def _sim_replaced(self, port: CellPort) -> bool:
        """A sim subscribes to the cell's commands that did not when the command in flight went out (checked
        once a second: a graph query)."""
        now = time.monotonic()
        if not port.sim_endpoints or now - port.last_sim_check < 1.0:
            return False
        port.last_sim_check = now
        # read the graph itself: a killed sim's lease can run out as its successor joins, the count unchanged
        now_listening = frozenset(bytes(info.endpoint_gid) for info in
                                  self.get_subscriptions_info_by_topic(port.command_publisher().topic_name)
                                  if info.node_name == names.SIM_NODE)
        return bool(now_listening - port.sim_endpoints)

    def _request_frame(self, port: CellPort, waited: float) -> None:
        after = self._p("request_frame_after")
        now = time.monotonic()
        if after <= 0 or waited < after or now - port.last_reset_request < after:
            return
        if port.reset_future is not None and not port.reset_future.done():
            # unanswered for request_frame_after s: the server that took it is gone (a killed sim); ask again
            port.reset_client.remove_pending_request(port.reset_future)
            port.reset_future = None
        if not port.reset_client.service_is_ready():
            return
        port.last_reset_request = now
        port.cell.counts["resets_requested"] += 1
        self.get_logger().info(f"{port.label + ': ' if port.label else ''}no usable heightmap for {waited:.1f} s: "
                               "asking for a new scene")
        port.reset_future = port.reset_client.call_async(Trigger.Request())

    # --- outputs ---------------------------------------------------------------------------
    def _publish_q_map(self, port: CellPort, pending: Pending) -> None:
        d = pending.decision
        if port.q_map_pub.get_subscription_count() == 0 or d.q_maps is None:
            return
        picture = q_map_picture(d.q_map(), d.row, d.col, pending.pose[3])
        port.q_map_pub.publish(numpy_to_image(picture, "rgb8", to_time_msg(pending.state.stamp_ns * 1e-9),
                                              names.WORLD_FRAME))

    def _publish_metrics(self, port: CellPort, step: Step, mask_cells: int) -> None:
        successes = self.record.successes if self.fleet else self.run.successes
        values = metrics_values(port.cell, self.agent, successes, step.pending.decision, port.last_stats,
                                port.last_loss, step.target, mask_cells)
        if self.fleet:
            values.update(cell=port.label, fleet_attempts=self.record.attempts_total,
                          **{f"learner_{k}": v for k, v in self.learner.stats().items()})
        status = DiagnosticStatus(name="policy_node", hardware_id="policy_node", message=port.cell.phase)
        warn = port.cell.counts["timeouts"] or port.cell.counts["lost_states"]
        status.level = DiagnosticStatus.WARN if warn else DiagnosticStatus.OK
        status.values = [KeyValue(key=k, value=(f"{v:.6g}" if isinstance(v, float) else str(v))) for k, v in values.items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        port.metrics_pub.publish(array)

    def on_shutdown(self) -> None:
        """Called by run_node on the way out: final checkpoint and tables."""
        if self.fleet:
            for port in self.ports:
                if port.cell.phase == WAIT_NEXT_STATE:  # executed, s' not in yet (its cell stopped first)
                    self.learner.submit(port.label, self.loop.state_lost(port.cell, self.conditioning.target()))
                port.cell.forget_command()  # steps still waiting on their s' decision: learnt without it
                while port.cell.stranded:
                    self.learner.submit(port.label, port.cell.stranded.pop(0))
            self.learner.close()  # learns what is queued first
            self.record.close()
            self._log(f"learner: {self.learner.stats()}")
        else:
            self.run.close()


def main(args=None) -> int:
    return run_node(PolicyNode, args, __doc__)


if __name__ == "__main__":
    raise SystemExit(main())
