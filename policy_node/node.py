"""policy_node: online DQN push/grasp over DDS (see msgs_doc/policy_node.md).

The loop (policy_node.loop, ROS-free): heightmap pair s -> decide -> command -> outcome -> the first
heightmap pair stamped at or after the outcome (s') -> decide on s' and send that command at once (the
sim executes it while we train) -> learn from (s, a, r, s') -> repeat. This module only translates
messages, keeps the run directory and watches the clock.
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
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from sensor_msgs.msg import Image
from std_msgs.msg import String
from std_srvs.srv import Trigger

from cell_contract import names
from cell_contract.grid import HeightmapGrid
from cell_contract.images import ImageFormatError, color_to_rgb, image_to_numpy, numpy_to_image
from cell_contract.messages import grid_from_metadata, pose_stamped
from cell_contract.node_main import run_node
from cell_contract.outcome import from_status
from cell_contract.pairing import StampPairer
from cell_contract.params import check_choice, declare, declare_workspace
from cell_contract.qos import EVENT_QUEUE_DEPTH, latched_qos, stream_qos
from cell_contract.sim_time import to_nanoseconds, to_time_msg

from . import parameters as table
from .agent import CheckpointError, DQNAgent, EpsilonSchedule, shipped_model
from .attempt_log import RunRecord, metrics_values
from .conditioning import Conditioning
from .loop import COUNTERS, DONE, WAIT_NEXT_STATE, WAIT_OUTCOME, WAIT_SIM, WAIT_STATE, CellLoop, OnlineLoop, Pending, Step
from .state import Observation
from .visual import q_map_picture

MAX_PENDING_IMAGES = 8  # unpaired heightmap images kept per topic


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
        self.agent, extra = self._make_agent()
        self.agent.eval_mode = bool(self._p("eval"))
        self.loop = OnlineLoop(self.agent, avoid_repeats=bool(self._p("avoid_repeats")))
        self.cell = CellLoop(HeightmapGrid(workspace, self._p("resolution")), max_attempts=self._p("max_attempts"))
        self.cell.counts.update({k: int(extra.get(k, 0)) for k in COUNTERS})
        self.cell.actions = int(extra.get("actions", 0))
        self.conditioning = Conditioning(self, self.agent.config.use_target_mask)
        if self._p("hindsight"):
            self.loop.relabel = self.conditioning.relabel
        self.run = RunRecord(self.run_dir, self.agent, self.cell, self._p("metrics_block"), self._p("algo_name"),
                             resumed=bool(extra), log=self._log)
        self.last_loss, self.last_stats = math.nan, None

        stream, event = stream_qos(), stream_qos(EVENT_QUEUE_DEPTH)
        self.grasp_pub = self.create_publisher(PoseStamped, names.GRASP_COMMAND, event)
        self.push_pub = self.create_publisher(PoseStamped, names.PUSH_COMMAND, event)
        self.metrics_pub = self.create_publisher(DiagnosticArray, names.POLICY_METRICS, stream)
        self.q_map_pub = self.create_publisher(Image, names.Q_MAP, stream)
        self._pairs = StampPairer(MAX_PENDING_IMAGES)
        self.create_subscription(Image, names.HEIGHTMAP_COLOR, lambda m: self._on_image("color", m), stream)
        self.create_subscription(Image, names.HEIGHTMAP_DEPTH, lambda m: self._on_image("depth", m), stream)
        self.create_subscription(MapMetaData, names.HEIGHTMAP_METADATA, self._on_metadata, latched_qos())
        self.create_subscription(DiagnosticArray, names.OUTCOME, self._on_outcome, event)
        self.create_subscription(String, names.TARGET_SHAPE, self.conditioning.on_target_topic, latched_qos())
        self.reset_client = self.create_client(Trigger, names.RESET_SCENE_SERVICE)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        self._last_reset_request = 0.0
        self._reset_future = None
        self.create_timer(0.25, self._watchdog)
        self.get_logger().info(
            f"policy ready: replay {self.agent.config.replay}, {'eval' if self.agent.eval_mode else 'train'}, "
            f"device {self.agent.device}, {self.cell.counts['attempts']} attempts so far, run_dir {self.run_dir}")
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
            self.cell.max_attempts = int(values["max_attempts"])
        if "target_shape" in values or "identifier" in values:
            self.conditioning.describe()

    # --- inputs ----------------------------------------------------------------------------
    def _on_metadata(self, msg: MapMetaData) -> None:
        try:
            grid = grid_from_metadata(msg, self.cell.grid.workspace.z_max)
        except (ValueError, TypeError) as error:
            self.get_logger().warn(f"ignoring unusable /heightmap/metadata: {error}", throttle_duration_sec=5.0)
            return
        old = self.cell.grid
        reason = self.loop.new_grid(self.cell, grid)
        if reason:
            self.get_logger().warn(f"ignoring /heightmap/metadata: {reason}", throttle_duration_sec=5.0)
            return
        if grid.shape != old.shape:
            self._pairs.clear()  # validated against the old grid: forget them
        if grid != old:
            ws = grid.workspace
            self.get_logger().info(f"heightmap grid: {grid.height}x{grid.width} at {grid.resolution:.4g} m from "
                                   f"({ws.x_min:.3f}, {ws.y_min:.3f})")

    def _on_image(self, kind: str, msg: Image) -> None:
        stamp = to_nanoseconds(msg.header.stamp)
        pair = self._pairs.offer(kind, stamp, msg)
        if pair is not None:
            observation = self._observation(*pair, stamp)
            if observation is not None:
                self._handle(self.loop.on_state(self.cell, observation, self.conditioning.target()))

    def _observation(self, color_msg: Image, depth_msg: Image, stamp: int) -> Observation | None:
        try:
            color = color_to_rgb(image_to_numpy(color_msg), color_msg.encoding)
            if depth_msg.encoding != "32FC1":
                raise ImageFormatError(f"depth heightmap encoding {depth_msg.encoding!r}, expected 32FC1")
            observation = Observation(color.copy(), image_to_numpy(depth_msg), stamp_ns=stamp)
        except (ImageFormatError, ValueError) as error:
            self.get_logger().warn(f"dropping heightmap pair: {error}", throttle_duration_sec=5.0)
            return None
        if observation.shape != self.cell.grid.shape:
            self.get_logger().warn(f"heightmap {observation.shape} does not match the grid {self.cell.grid.shape}; "
                                   "waiting for /heightmap/metadata", throttle_duration_sec=5.0)
            return None
        return self.conditioning.condition(observation)

    def _on_outcome(self, msg: DiagnosticArray) -> None:
        stamp = to_nanoseconds(msg.header.stamp)
        for status in msg.status:
            try:
                outcome = from_status(status, stamp)
            except ValueError as error:
                self.get_logger().warn(f"ignoring malformed outcome: {error}", throttle_duration_sec=5.0)
                continue
            self.conditioning.on_outcome_target(outcome.target_shape)
            step, warning = self.loop.on_outcome(self.cell, outcome, self.conditioning.target())
            if warning:
                self.get_logger().warn(warning, throttle_duration_sec=5.0)
            self._handle(step)

    # --- the loop's results ----------------------------------------------------------------
    def _handle(self, result: Pending | Step | None) -> None:
        """Send a new command; for a completed step first send the next one, then learn and record."""
        if isinstance(result, Pending):
            self._dispatch(result)
        elif isinstance(result, Step):
            if result.next_pending is not None:
                self._dispatch(result.next_pending)  # the sim starts on it while we train below
            stats = self.loop.learn(result)
            if stats is not None:
                self.last_stats, self.last_loss = stats, stats.loss
            self._record(result)

    def _dispatch(self, pending: Pending) -> None:
        self._send()
        self._publish_q_map(pending)

    def _send(self) -> None:
        """Publish the pending command once the sim listens (a command nobody hears is lost)."""
        pending = self.cell.pending
        publisher = self.grasp_pub if pending.decision.primitive == "grasp" else self.push_pub
        if publisher.get_subscription_count() < self._p("command_listeners"):
            return  # the watchdog retries
        # stamped with the state decided on
        publisher.publish(pose_stamped(*pending.pose, stamp=to_time_msg(pending.state.stamp_ns * 1e-9)))
        self.loop.sent(self.cell)

    def _record(self, step: Step) -> None:
        self.run.record(step, f"{time.time():.3f}")
        mask = step.pending.state.mask
        self._publish_metrics(step, int(mask.sum()) if mask is not None else -1)
        self.run.after_attempt(step, self._p("checkpoint_every"))

    def _log(self, text: str) -> None:
        if rclpy.ok():
            self.get_logger().info(text)
        else:  # during shutdown the ROS logger can no longer publish
            print(f"[policy_node] {text}", file=sys.stderr, flush=True)

    # --- time-outs and re-synchronisation --------------------------------------------------
    def _watchdog(self) -> None:
        cell, waited = self.cell, self.cell.waited()
        if cell.phase == WAIT_SIM and cell.pending is not None:
            self._send()
        elif cell.phase == WAIT_OUTCOME and waited > self._p("outcome_timeout"):
            self.get_logger().warn(f"no outcome for {cell.pending.decision.primitive} after {waited:.0f} s: "
                                   "re-synchronising")
            self._handle(self.loop.outcome_timeout(cell))
        elif cell.phase == WAIT_NEXT_STATE and waited > self._p("state_timeout"):
            self.get_logger().warn(f"no heightmap at/after the outcome after {waited:.0f} s: learning without s'")
            self._handle(self.loop.state_lost(cell, self.conditioning.target()))
        elif cell.phase == DONE and not cell.finished():  # max_attempts was raised at runtime
            cell.set_phase(WAIT_STATE)
        elif cell.phase == WAIT_STATE:
            if cell.latest is not None and cell.pending is None and waited > 1.0:
                self._handle(self.loop.act(cell, cell.latest))  # e.g. after a busy rejection
            else:
                self._request_frame(waited)

    def _request_frame(self, waited: float) -> None:
        after = self._p("request_frame_after")
        now = time.monotonic()
        if after <= 0 or waited < after or now - self._last_reset_request < after:
            return
        if self._reset_future is not None and not self._reset_future.done():
            # unanswered for request_frame_after s: the server that took it is gone (a killed sim); ask again
            self.reset_client.remove_pending_request(self._reset_future)
            self._reset_future = None
        if not self.reset_client.service_is_ready():
            return
        self._last_reset_request = now
        self.cell.counts["resets_requested"] += 1
        self.get_logger().info(f"no usable heightmap for {waited:.1f} s: asking for a new scene")
        self._reset_future = self.reset_client.call_async(Trigger.Request())

    # --- outputs ---------------------------------------------------------------------------
    def _publish_q_map(self, pending: Pending) -> None:
        d = pending.decision
        if self.q_map_pub.get_subscription_count() == 0 or d.q_maps is None:
            return
        picture = q_map_picture(d.q_map(), d.row, d.col, pending.pose[3])
        self.q_map_pub.publish(numpy_to_image(picture, "rgb8", to_time_msg(pending.state.stamp_ns * 1e-9), names.WORLD_FRAME))

    def _publish_metrics(self, step: Step, mask_cells: int) -> None:
        values = metrics_values(self.cell, self.agent, self.run.successes, step.pending.decision, self.last_stats,
                                self.last_loss, step.target, mask_cells)
        status = DiagnosticStatus(name="policy_node", hardware_id="policy_node", message=self.cell.phase)
        warn = self.cell.counts["timeouts"] or self.cell.counts["lost_states"]
        status.level = DiagnosticStatus.WARN if warn else DiagnosticStatus.OK
        status.values = [KeyValue(key=k, value=(f"{v:.6g}" if isinstance(v, float) else str(v))) for k, v in values.items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self.metrics_pub.publish(array)

    def on_shutdown(self) -> None:
        """Called by run_node on the way out: final checkpoint and tables."""
        self.run.close()


def main(args=None) -> int:
    return run_node(PolicyNode, args, __doc__)


if __name__ == "__main__":
    raise SystemExit(main())
