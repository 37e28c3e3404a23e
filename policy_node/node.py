"""policy_node: online DQN push/grasp over DDS (see msgs_doc/policy_node.md).

The loop: heightmap pair s -> decide -> command -> outcome -> the first heightmap pair stamped at or
after the outcome (s') -> decide on s' and send that command at once (the sim executes it while we
train) -> learn from (s, a, r, s') -> repeat. The science is in the ROS-free core (agent, replay,
rewards); this module only translates messages, keeps the run directory and watches the clock.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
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
from cell_contract.grid import HeightmapGrid, Workspace
from cell_contract.images import ImageFormatError, color_to_rgb, image_to_numpy, numpy_to_image
from cell_contract.node_main import run_node
from cell_contract.outcome import Outcome, from_status
from cell_contract.params import check_choice, declare
from cell_contract.shapes import SHAPES
from cell_contract.qos import EVENT_QUEUE_DEPTH, latched_qos, stream_qos
from cell_contract.sim_time import to_nanoseconds, to_time_msg

from .agent import OPTIMIZERS, AgentConfig, CheckpointError, Decision, DQNAgent, EpsilonSchedule, Transition, shipped_model
from .geometry import action_pose, yaw_quaternion
from .network import PRECISIONS
from .records import AttemptLog, SuccessTracker, write_metrics_csv
from .replay import REPLAY_STRATEGIES
from .rewards import change_detected, compute_reward
from .shape_identifier import IdentifierError, ShapeIdentifier, TargetConditioner, effective_target, load_identifier
from .state import Observation
from .visual import q_map_picture

WAIT_STATE, WAIT_SIM, WAIT_OUTCOME, WAIT_NEXT_STATE, DONE = "wait_state", "wait_sim", "wait_outcome", "wait_next_state", "done"
MAX_PENDING_IMAGES = 8  # unpaired heightmap images kept per topic
# The identifier runs on one torch thread: ~10 ms per 224 x 224 mask on this 2-core machine, where two threads
# beside a busy sim stall at OpenMP barriers (measured 88 ms). The decision keeps its own thread setting.
IDENTIFIER_THREADS = 1
RUNTIME_PARAMETERS = ("target_shape", "identifier", "eval", "max_attempts", "checkpoint_every", "outcome_timeout", "state_timeout",
                      "request_frame_after", "epsilon_start", "epsilon_end", "epsilon_decay_steps", "lr")


@dataclass
class Pending:
    """The command in flight: the state it was decided on, the decision and the pose sent."""

    state: Observation
    decision: Decision
    pose: tuple[float, float, float, float]  # x, y, z, yaw
    sent: float = 0.0  # monotonic wall time


class PolicyNode(Node):
    """DQN push/grasp policy, trained online from the cell's outcomes."""

    def __init__(self) -> None:
        super().__init__("policy_node")
        self._declare_parameters()
        self.run_dir = Path(self._p("run_dir")).expanduser()
        self.checkpoint_dir = self.run_dir / "checkpoints"
        self.grid = HeightmapGrid(Workspace(**{f"{a}_{b}": self._p(f"workspace_{a}_{b}") for a in "xyz" for b in ("min", "max")}),
                                  self._p("resolution"))
        self.agent, extra = self._make_agent()
        self.agent.eval_mode = bool(self._p("eval"))
        self.conditioner = TargetConditioner(self.agent.config.use_target_mask, self._load_identifier(self._p("identifier")))
        self._sim_target = ""  # the sim's target in force ('' = untargeted or none known yet)
        self._sim_target_topic = False  # the sim publishes it on /grasp_cell/target_shape (else: from outcomes)
        self._described = None  # (target, identifier) last logged, see _describe_conditioning
        self.actions = int(extra.get("actions", 0))  # transitions recorded (grasps + pushes + rejections)
        self.counts = {k: int(extra.get(k, 0)) for k in ("attempts", "pushes", "rejected", "timeouts", "lost_states", "resets_requested")}
        self.attempt_log = AttemptLog(self.run_dir / "attempts.csv", keep_actions=self.actions if extra else None)
        self.successes = SuccessTracker.from_rows(self.attempt_log.rows_kept)
        self.last_loss = math.nan
        self.last_stats = None
        self._saved_at = (self.actions, self.agent.steps) if extra else None

        stream = stream_qos()
        event = stream_qos(EVENT_QUEUE_DEPTH)
        self.grasp_pub = self.create_publisher(PoseStamped, names.GRASP_COMMAND, event)
        self.push_pub = self.create_publisher(PoseStamped, names.PUSH_COMMAND, event)
        self.metrics_pub = self.create_publisher(DiagnosticArray, names.POLICY_METRICS, stream)
        self.q_map_pub = self.create_publisher(Image, names.Q_MAP, stream)
        self.create_subscription(Image, names.HEIGHTMAP_COLOR, lambda m: self._on_image("color", m), stream)
        self.create_subscription(Image, names.HEIGHTMAP_DEPTH, lambda m: self._on_image("depth", m), stream)
        self.create_subscription(MapMetaData, names.HEIGHTMAP_METADATA, self._on_metadata, latched_qos())
        self.create_subscription(DiagnosticArray, names.OUTCOME, self._on_outcome, event)
        self.create_subscription(String, names.TARGET_SHAPE, self._on_target_shape, latched_qos())
        self.reset_client = self.create_client(Trigger, names.RESET_SCENE_SERVICE)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._images: dict[str, dict[int, Image]] = {"color": {}, "depth": {}}
        self.latest: Observation | None = None
        self.phase = WAIT_STATE
        self.pending: Pending | None = None
        self.outcome: Outcome | None = None
        self.avoid: list[tuple[int, int, int, int]] = []  # failed actions since the scene last changed
        self._phase_since = time.monotonic()
        self._last_reset_request = 0.0
        self._reset_future = None
        self._started = time.time()
        self.create_timer(0.25, self._watchdog)
        self.get_logger().info(
            f"policy ready: replay {self.agent.config.replay}, {'eval' if self.agent.eval_mode else 'train'}, "
            f"device {self.agent.device}, {self.counts['attempts']} attempts so far, run_dir {self.run_dir}")
        self._describe_conditioning()

    # --- parameters ------------------------------------------------------------------------
    def _declare_parameters(self) -> None:
        d = AgentConfig()
        ws = Workspace()
        declare(self, "run_dir", "runs/policy", "directory for attempts.csv, metrics.csv and checkpoints/", read_only=True)
        declare(self, "resume", False, "continue from run_dir/checkpoints if it holds a checkpoint", read_only=True)
        declare(self, "init_checkpoint", "", "checkpoint or model (a directory or the .pt file) to start from, e.g. "
                "models/default, the shipped network ('default' names it too)", read_only=True)
        declare(self, "eval", False, "greedy actions, no learning, no checkpoints (measure a frozen policy)")
        declare(self, "target_shape", "", "targeted mode: +1 when this shape is lifted, -1 for another ('' = untargeted; "
                "the outcome's target_shape wins when set)", choices=("",) + SHAPES)
        declare(self, "identifier", "", "shape identifier file (grasp_cell identify): given at start, the network takes a "
                "5th input channel, the target's mask from it ('' = none: 4 channels)")
        declare(self, "max_attempts", 0, "stop acting after this many grasp attempts (0 = never)", 0, 10**9)
        declare(self, "checkpoint_every", 50, "grasp attempts between checkpoints (0 = only at shutdown)", 0, 10**6)
        declare(self, "metrics_block", 50, "grasp attempts per metrics.csv row", 1, 10**6, read_only=True)
        declare(self, "algo_name", "", "metrics.csv `algo` column ('' = DQN-<replay>)", read_only=True)
        declare(self, "command_listeners", 1, "send a command only once this many subscribers listen to it: the sim, "
                "plus e.g. a bag recorder that must see every command", 1, 64)
        declare(self, "outcome_timeout", 30.0, "wall seconds to wait for a command's outcome before re-synchronising", 0.5, 3600.0)
        declare(self, "state_timeout", 10.0, "wall seconds to wait for s' after an outcome", 0.5, 3600.0)
        declare(self, "request_frame_after", 5.0, "wall seconds without a usable heightmap before asking the sim for a "
                "new scene on /grasp_cell/reset_scene (0 = never)", 0.0, 3600.0)
        for axis in ("x", "y", "z"):
            for bound in ("min", "max"):
                key = f"{axis}_{bound}"
                declare(self, f"workspace_{key}", getattr(ws, key), f"workspace {key} (m) until /heightmap/metadata arrives",
                        -2.0, 2.0, read_only=True)
        declare(self, "resolution", 0.002, "heightmap cell size (m) until /heightmap/metadata arrives", 0.0005, 0.1, read_only=True)
        # agent hyper-parameters (AgentConfig)
        declare(self, "replay", d.replay, "replay strategy", choices=REPLAY_STRATEGIES, read_only=True)
        declare(self, "tail_length", d.tail_length, "replay tail: the most recent experiences", 1, 10**6, read_only=True)
        declare(self, "tail_fraction", d.tail_fraction, "tail_prioritized: share of draws from the tail", 0.0, 1.0, read_only=True)
        declare(self, "batch_size", d.batch_size, "experiences replayed per update", 0, 256, read_only=True)
        declare(self, "priority_exponent", d.priority_exponent, "prioritized: power law over surprise rank", 1.0, 10.0, read_only=True)
        declare(self, "replay_capacity", d.replay_capacity, "experiences kept (oldest evicted)", 1, 10**7, read_only=True)
        declare(self, "replay_relabel", d.replay_relabel, "recompute max Q(s') of replayed experiences", read_only=True)
        declare(self, "lr", d.lr, "learning rate", 1e-7, 1.0)
        declare(self, "optimizer", d.optimizer, "optimizer", choices=OPTIMIZERS, read_only=True)
        declare(self, "weight_decay", d.weight_decay, "L2 weight decay", 0.0, 1.0, read_only=True)
        declare(self, "gamma", d.gamma, "future discount", 0.0, 0.99, read_only=True)
        declare(self, "epsilon_start", d.epsilon_start, "exploration at step 0", 0.0, 1.0)
        declare(self, "epsilon_end", d.epsilon_end, "exploration floor", 0.0, 1.0)
        declare(self, "epsilon_decay_steps", d.epsilon_decay_steps, "e-folding steps of epsilon (0 = always epsilon_end)", 0.0, 1e7)
        declare(self, "grasp_only", d.grasp_only, "never push", read_only=True)
        declare(self, "grasp_symmetry", d.grasp_symmetry, "also train each grasp at yaw + pi", read_only=True)
        declare(self, "mask_empty_cells", d.mask_empty_cells, "grasp only on object cells, push only near objects", read_only=True)
        declare(self, "min_object_height", d.min_object_height, "height (m) above which a cell is an object", 0.0, 0.2, read_only=True)
        declare(self, "push_reach_cells", d.push_reach_cells, "pushes start within this many cells of an object", 0, 200, read_only=True)
        declare(self, "avoid_repeats", True, "do not repeat an action that failed on a scene that has not changed since",
                read_only=True)
        declare(self, "avoid_radius_cells", d.avoid_radius_cells, "half-size of the square skipped around such an action",
                0, 100, read_only=True)
        declare(self, "network", d.network, "Q network size", choices=("small", "large"), read_only=True)
        declare(self, "precision", d.precision, "auto = bf16 convolutions on CPUs with native bf16", choices=PRECISIONS, read_only=True)
        declare(self, "device", d.device, "auto (CUDA when available), cpu, cuda, cuda:N", read_only=True)
        declare(self, "threads", d.threads, "torch threads for decisions (0 = every core)", 0, 256, read_only=True)
        declare(self, "learn_threads", d.learn_threads, "torch threads for updates, which overlap the sim's next "
                "primitive (0 = every core but one)", 0, 256, read_only=True)
        declare(self, "seed", d.seed, "seed of the network init, exploration and replay sampling", 0, 2**31 - 1, read_only=True)

    def _p(self, name: str):
        return self.get_parameter(name).value

    def _agent_config(self) -> AgentConfig:
        keys = ("replay", "tail_length", "tail_fraction", "batch_size", "priority_exponent", "replay_capacity",
                "replay_relabel", "lr", "optimizer", "weight_decay", "gamma", "epsilon_start", "epsilon_end",
                "epsilon_decay_steps", "grasp_only", "grasp_symmetry", "mask_empty_cells", "min_object_height",
                "push_reach_cells", "avoid_radius_cells", "network", "precision", "device", "threads", "learn_threads", "seed")
        # the mask channel is architecture: it follows the configuration, not whether the file loads
        return AgentConfig(**{k: self._p(k) for k in keys}, use_target_mask=bool(self._p("identifier")))

    def _make_agent(self) -> tuple[DQNAgent, dict]:
        config = self._agent_config()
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
            if param.name in ("epsilon_start", "epsilon_end", "epsilon_decay_steps", "lr") and hasattr(self, "agent"):
                if param.name == "lr":
                    for group in self.agent.optimizer.param_groups:
                        group["lr"] = float(param.value)
                else:
                    e = self.agent.epsilon
                    values = {"epsilon_start": e.start, "epsilon_end": e.end, "epsilon_decay_steps": e.decay_steps}
                    values[param.name] = float(param.value)
                    self.agent.epsilon = EpsilonSchedule(values["epsilon_start"], values["epsilon_end"], values["epsilon_decay_steps"])
            elif param.name == "eval" and hasattr(self, "agent"):
                self.agent.eval_mode = bool(param.value)
            elif param.name == "target_shape":
                reason = check_choice("target_shape", param.value, ("",) + SHAPES)
                if reason:
                    return SetParametersResult(successful=False, reason=reason)
            elif param.name == "identifier" and hasattr(self, "conditioner"):
                reason = self._swap_identifier(str(param.value))
                if reason:
                    return SetParametersResult(successful=False, reason=reason)
            elif param.name in ("replay", "optimizer", "network", "precision"):
                choices = {"replay": REPLAY_STRATEGIES, "optimizer": OPTIMIZERS, "network": ("small", "large"),
                           "precision": PRECISIONS}[param.name]
                reason = check_choice(param.name, param.value, choices)
                if reason:
                    return SetParametersResult(successful=False, reason=reason)
        if hasattr(self, "conditioner") and any(p.name in ("target_shape", "identifier") for p in parameters):
            values = {p.name: str(p.value) for p in parameters}
            self._describe_conditioning(values.get("target_shape"), values.get("identifier"))
        return SetParametersResult(successful=True)

    # --- targeted mode (logic in shape_identifier.TargetConditioner) ----------------------
    def _load_identifier(self, path: str) -> ShapeIdentifier | None:
        if not path:
            return None
        try:
            identifier = load_identifier(path, threads=IDENTIFIER_THREADS)
        except IdentifierError as error:
            self.get_logger().error(f"identifier unusable, the target mask channel stays all zeros: {error}")
            return None
        accuracy = identifier.metadata.get("heldout_blob_accuracy")
        self.get_logger().info(f"identifier loaded from {path} (held-out blob accuracy {accuracy})")
        return identifier

    def _swap_identifier(self, path: str) -> str | None:
        """Load another identifier at runtime; the reason it cannot be, or None."""
        if not self.agent.config.use_target_mask:
            return ("the policy started without an identifier, so its network has no mask channel; "
                    "restart it with identifier:=FILE")
        if not path:
            self.conditioner.identifier = None
            return None
        try:
            self.conditioner.identifier = load_identifier(path, threads=IDENTIFIER_THREADS)
        except IdentifierError as error:
            return str(error)
        return None

    def _target(self, parameter_target: str | None = None) -> str:
        """The target the reward and the mask follow (the sim's when it has one, see effective_target)."""
        own = self._p("target_shape") if parameter_target is None else parameter_target
        return effective_target(own, self._sim_target)

    def _describe_conditioning(self, parameter_target: str | None = None, identifier_path: str | None = None) -> None:
        """Log what the observations are conditioned on, once per change of target or identifier."""
        target = self._target(parameter_target)
        path = self._p("identifier") if identifier_path is None else identifier_path
        if self._described == (target, path, self.conditioner.identifier is not None):
            return
        self._described = (target, path, self.conditioner.identifier is not None)
        level, message = self.conditioner.describe(target, path)
        if level == "warn":  # rclpy refuses two severities from one call site, so two calls
            self.get_logger().warn(message)
        else:
            self.get_logger().info(message)

    # --- inputs ----------------------------------------------------------------------------
    def _on_metadata(self, msg: MapMetaData) -> None:
        try:
            res = float(msg.resolution)
            x0, y0, z0 = msg.origin.position.x, msg.origin.position.y, msg.origin.position.z
            z_max = max(self.grid.workspace.z_max, z0 + 1e-3)
            grid = HeightmapGrid(Workspace(x0, x0 + msg.width * res, y0, y0 + msg.height * res, z0, z_max), res)
        except (ValueError, TypeError) as error:
            self.get_logger().warn(f"ignoring unusable /heightmap/metadata: {error}", throttle_duration_sec=5.0)
            return
        if grid.shape != self.grid.shape:
            # states of another size cannot share the replay memory (minibatches), nor be acted on in this grid
            stored = self.agent.memory.get([len(self.agent.memory) - 1])[0].state.shape if len(self.agent.memory) else None
            if stored is not None and stored != grid.shape:
                self.get_logger().warn(f"ignoring /heightmap/metadata: a {grid.height}x{grid.width} grid does not fit the "
                                       f"{stored[0]}x{stored[1]} states in the replay memory", throttle_duration_sec=5.0)
                return
            self._images = {"color": {}, "depth": {}}  # validated against the old grid: forget them
            self.latest = None
            if self.pending is not None and self.phase != DONE:
                self.pending, self.outcome = None, None
                self._set_phase(WAIT_STATE)
        if grid != self.grid:
            self.get_logger().info(f"heightmap grid: {grid.height}x{grid.width} at {res:.4g} m from ({x0:.3f}, {y0:.3f})")
        self.grid = grid

    def _on_image(self, kind: str, msg: Image) -> None:
        stamp = to_nanoseconds(msg.header.stamp)
        other = "depth" if kind == "color" else "color"
        if stamp in self._images[other]:
            partner = self._images[other].pop(stamp)
            color, depth = (msg, partner) if kind == "color" else (partner, msg)
            for queue in self._images.values():  # older unpaired images will never pair now
                for old in [s for s in queue if s < stamp]:
                    del queue[old]
            observation = self._observation(color, depth, stamp)
            if observation is not None:
                self._on_state(observation)
            return
        queue = self._images[kind]
        queue[stamp] = msg
        while len(queue) > MAX_PENDING_IMAGES:
            del queue[min(queue)]

    def _observation(self, color_msg: Image, depth_msg: Image, stamp: int) -> Observation | None:
        try:
            color = color_to_rgb(image_to_numpy(color_msg), color_msg.encoding)
            if depth_msg.encoding != "32FC1":
                raise ImageFormatError(f"depth heightmap encoding {depth_msg.encoding!r}, expected 32FC1")
            depth = image_to_numpy(depth_msg)
            observation = Observation(color.copy(), depth, stamp_ns=stamp)
        except (ImageFormatError, ValueError) as error:
            self.get_logger().warn(f"dropping heightmap pair: {error}", throttle_duration_sec=5.0)
            return None
        if observation.shape != self.grid.shape:
            self.get_logger().warn(f"heightmap {observation.shape} does not match the grid {self.grid.shape}; "
                                   "waiting for /heightmap/metadata", throttle_duration_sec=5.0)
            return None
        observation, problem = self.conditioner.condition(observation, self._target())
        if problem:
            self.get_logger().warn(problem, throttle_duration_sec=5.0)
        return observation

    def _on_outcome(self, msg: DiagnosticArray) -> None:
        stamp = to_nanoseconds(msg.header.stamp)
        for status in msg.status:
            try:
                outcome = from_status(status, stamp)
            except ValueError as error:
                self.get_logger().warn(f"ignoring malformed outcome: {error}", throttle_duration_sec=5.0)
                continue
            if not self._sim_target_topic:  # an outcome names its attempt's target, not the next scene's
                self._note_sim_target(outcome.target_shape)
            self._handle_outcome(outcome)

    def _on_target_shape(self, msg: String) -> None:
        self._sim_target_topic = True
        self._note_sim_target(msg.data)

    def _note_sim_target(self, target: str) -> None:
        if target not in ("",) + SHAPES:
            shown = target if len(target) <= 40 else f"{target[:40]}... ({len(target)} characters)"
            self.get_logger().warn(f"the sim names an unknown target_shape {shown!r}; ignored", throttle_duration_sec=5.0)
            return
        own = self._p("target_shape")
        if target and own and target != own:
            self.get_logger().warn(f"target_shape {own!r} differs from the sim's {target!r}: the sim's wins (reward and "
                                   "mask)", throttle_duration_sec=30.0)
        if target != self._sim_target:
            self._sim_target = target
            self._describe_conditioning()

    # --- the loop --------------------------------------------------------------------------
    def _set_phase(self, phase: str) -> None:
        self.phase = phase
        self._phase_since = time.monotonic()

    def _on_state(self, obs: Observation) -> None:
        self.latest = obs
        if self.phase == WAIT_STATE:
            self._act(obs)
        elif self.phase == WAIT_NEXT_STATE and obs.stamp_ns >= self.outcome.stamp_ns:
            self._complete(obs)

    def _finished(self) -> bool:
        limit = self._p("max_attempts")
        return limit > 0 and self.counts["attempts"] >= limit

    def _act(self, obs: Observation, decision: Decision | None = None) -> None:
        if self._finished():
            self._set_phase(DONE)
            return
        decision = decision or self.agent.decide(obs, avoid=self.avoid)
        pose = action_pose(self.grid, decision.rotation, decision.row, decision.col, obs.depth, self.agent.config.num_rotations)
        self.pending = Pending(obs, decision, pose)
        self._set_phase(WAIT_SIM)
        self._send()
        self._publish_q_map(obs, decision)

    def _send(self) -> None:
        """Publish the pending command once the sim listens (a command nobody hears is lost)."""
        publisher = self.grasp_pub if self.pending.decision.primitive == "grasp" else self.push_pub
        if publisher.get_subscription_count() < self._p("command_listeners"):
            return  # the watchdog retries
        x, y, z, yaw = self.pending.pose
        msg = PoseStamped()
        msg.header.stamp = to_time_msg(self.pending.state.stamp_ns * 1e-9)  # stamped with the state decided on
        msg.header.frame_id = names.WORLD_FRAME
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = x, y, z
        o = msg.pose.orientation
        o.x, o.y, o.z, o.w = yaw_quaternion(yaw)
        publisher.publish(msg)
        self.pending.sent = time.monotonic()
        self._set_phase(WAIT_OUTCOME)

    def _handle_outcome(self, outcome: Outcome) -> None:
        if self.phase != WAIT_OUTCOME or self.pending is None:
            self.get_logger().warn(f"unexpected {outcome.primitive} outcome while {self.phase}; ignored", throttle_duration_sec=5.0)
            return
        x, y, _, _ = self.pending.pose
        if outcome.primitive != self.pending.decision.primitive or not (
                math.isclose(outcome.x, x, abs_tol=1e-4) and math.isclose(outcome.y, y, abs_tol=1e-4)):
            self.get_logger().warn(f"outcome for another command ({outcome.primitive} at ({outcome.x:.3f}, {outcome.y:.3f})); ignored",
                                   throttle_duration_sec=5.0)
            return
        if not outcome.executed:
            self.counts["rejected"] += 1
            self.get_logger().warn(f"{outcome.primitive} rejected: {outcome.message}")
            if outcome.message.startswith("busy"):  # not the action's fault: do not learn, act again shortly
                self.pending = None
                self._set_phase(WAIT_STATE)
                return
            self.outcome = outcome
            self._complete(None)  # no new frame follows a rejection: s' = s
            return
        self.outcome = outcome
        self._set_phase(WAIT_NEXT_STATE)
        if self.latest is not None and self.latest.stamp_ns >= outcome.stamp_ns:
            self._complete(self.latest)  # s' arrived before the outcome

    def _complete(self, next_obs: Observation | None) -> None:
        """Reward, next decision (sent at once), then learning from (s, a, r, s')."""
        pending, outcome = self.pending, self.outcome
        d = pending.decision
        if next_obs is not None:
            changed = change_detected(pending.state.depth, next_obs.depth)
        else:
            changed = bool(outcome.executed and outcome.success)  # s' lost: the sim's own verdict
        target = self._target()
        # the sim judges target_hit when it knows the target; else compare the lifted object's shape
        target_hit = outcome.target_hit if outcome.target_shape else (bool(target) and outcome.object_shape == target)
        result = compute_reward(d.primitive, outcome.executed, outcome.success, changed, bool(target),
                                target_hit, outcome.scene_reset)
        if outcome.executed:
            if d.primitive == "grasp":
                self.counts["attempts"] += 1
                self.successes.add(target_hit if target else outcome.success)
            else:
                self.counts["pushes"] += 1

        # failed actions on a scene that did not change are not repeated (see DQNAgent.decide, avoid)
        if result.changed or outcome.scene_reset or (next_obs is None and outcome.executed):
            self.avoid.clear()
        elif result.reward <= 0 and self._p("avoid_repeats"):
            self.avoid = (self.avoid + [(d.primitive_index, d.rotation, d.row, d.col)])[-32:]
        # s' for learning: the new frame; a rejected command changed nothing (s' = s); a lost frame: none
        next_state = next_obs if next_obs is not None else (pending.state if not outcome.executed else None)
        acting_on = next_state
        if next_state is None:  # act on a newer frame if one came, else wait for the next
            fresh = self.latest is not None and self.latest.stamp_ns > pending.state.stamp_ns
            acting_on = self.latest if fresh else None
            self.latest = acting_on
        self.pending, self.outcome = None, None
        learn_first = not outcome.executed  # else the same greedy action would be chosen (and rejected) again
        stats = self._learn(pending, result, next_state, outcome, None) if learn_first else None
        next_decision = None
        if self._finished() or acting_on is None:
            self._set_phase(DONE if self._finished() else WAIT_STATE)
        else:
            next_decision = self.agent.decide(acting_on, avoid=self.avoid)
            self._act(acting_on, next_decision)  # the sim starts on it while we train below
        if not learn_first:
            reuse = next_decision if acting_on is next_state else None
            stats = self._learn(pending, result, next_state, outcome, reuse)
        self.actions += 1
        self._record(pending, outcome, result, target_hit, stats)
        self._after_attempt(outcome)

    def _learn(self, pending: Pending, result, next_state: Observation | None, outcome: Outcome,
               next_decision: Decision | None):
        """agent.learn on (s, a, r, s'); max Q(s') comes from the decision already made on s' when there is one."""
        if self.agent.eval_mode:
            return None
        next_value = 0.0
        if result.future and next_state is not None:
            next_value = next_decision.max_q if next_decision is not None else self.agent.max_q(next_state)
        stats = self.agent.learn(Transition(pending.state, pending.decision, result.reward, result.future, next_state,
                                            next_value, outcome.scene_reset))
        self.last_stats = stats
        return stats

    def _record(self, pending: Pending, outcome: Outcome, result, target_hit: bool, stats) -> None:
        d = pending.decision
        x, y, z, yaw = pending.pose
        self.attempt_log.write({
            "action": self.actions, "attempt": self.counts["attempts"], "primitive": d.primitive,
            "executed": outcome.executed, "x": x, "y": y, "z": z, "yaw": yaw, "rotation": d.rotation,
            "row": d.row, "col": d.col, "explored": d.explored, "q_value": d.q_value, "success": outcome.success,
            "reward": result.reward, "label": stats.label if stats else "", "target_shape": self._target(),
            "target_hit": target_hit, "changed": result.changed, "scene_reset": outcome.scene_reset,
            "epsilon": d.epsilon, "loss": stats.loss if stats else "", "replay_loss": stats.replay_loss if stats else "",
            "replay_size": len(self.agent.memory), "replay": self.agent.config.replay, "decision_ms": d.decision_ms,
            "update_ms": stats.update_ms if stats else "", "stamp_ns": pending.state.stamp_ns, "wall_time": f"{time.time():.3f}",
        })
        if stats is not None:
            self.last_loss = stats.loss
        self._publish_metrics(d, int(pending.state.mask.sum()) if pending.state.mask is not None else -1)

    def _after_attempt(self, outcome: Outcome) -> None:
        if not (outcome.executed and outcome.primitive == "grasp"):
            return
        block = self._p("metrics_block")
        if len(self.successes) % block == 0:
            write_metrics_csv(self.run_dir / "metrics.csv", self._algo(), self.successes.outcomes, block)
        every = self._p("checkpoint_every")
        if every > 0 and self.counts["attempts"] % every == 0:
            self.save_checkpoint()
        if self._finished():
            self.get_logger().info(f"max_attempts {self._p('max_attempts')} reached: stopping")
            self.save_checkpoint()

    def _algo(self) -> str:
        name = self._p("algo_name")
        return name or f"DQN-{self.agent.config.replay}" + ("-eval" if self.agent.eval_mode else "")

    def save_checkpoint(self) -> None:
        """Checkpoint into run_dir/checkpoints (skipped in eval mode and when nothing changed since the last)."""
        if self.agent.eval_mode or self._saved_at == (self.actions, self.agent.steps):
            return
        start = time.perf_counter()
        self.agent.save(self.checkpoint_dir, extra=dict(self.counts, actions=self.actions))
        self._saved_at = (self.actions, self.agent.steps)
        self._log(f"checkpoint at attempt {self.counts['attempts']} ({len(self.agent.memory)} experiences, "
                  f"{(time.perf_counter() - start) * 1e3:.0f} ms)")

    def _log(self, text: str) -> None:
        if rclpy.ok():
            self.get_logger().info(text)
        else:  # during shutdown the ROS logger can no longer publish
            print(f"[policy_node] {text}", file=sys.stderr, flush=True)

    # --- time-outs and re-synchronisation --------------------------------------------------
    def _watchdog(self) -> None:
        waited = time.monotonic() - self._phase_since
        if self.phase == WAIT_SIM and self.pending is not None:
            self._send()
        elif self.phase == WAIT_OUTCOME and waited > self._p("outcome_timeout"):
            self.counts["timeouts"] += 1
            self.get_logger().warn(f"no outcome for {self.pending.decision.primitive} after {waited:.0f} s: re-synchronising")
            self._resync()
        elif self.phase == WAIT_NEXT_STATE and waited > self._p("state_timeout"):
            self.counts["lost_states"] += 1
            self.get_logger().warn(f"no heightmap at/after the outcome after {waited:.0f} s: learning without s'")
            self._complete(None)
        elif self.phase == DONE and not self._finished():  # max_attempts was raised at runtime
            self._set_phase(WAIT_STATE)
        elif self.phase == WAIT_STATE:
            if self.latest is not None and self.pending is None and waited > 1.0:
                self._act(self.latest)  # e.g. after a busy rejection
            else:
                self._request_frame(waited)

    def _resync(self) -> None:
        """Forget the command in flight; act on the next heightmap (asking for one if none comes)."""
        sent_at = self.pending.state.stamp_ns if self.pending else 0
        self.pending, self.outcome = None, None
        self.avoid.clear()
        self._set_phase(WAIT_STATE)
        if self.latest is not None and self.latest.stamp_ns != sent_at:
            self._act(self.latest)  # a newer state arrived meanwhile (e.g. a restarted sim's first frame)
        else:
            self.latest = None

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
        self.counts["resets_requested"] += 1
        self.get_logger().info(f"no usable heightmap for {waited:.1f} s: asking for a new scene")
        self._reset_future = self.reset_client.call_async(Trigger.Request())

    # --- outputs ---------------------------------------------------------------------------
    def _publish_q_map(self, obs: Observation, d: Decision) -> None:
        if self.q_map_pub.get_subscription_count() == 0 or d.q_maps is None:
            return
        picture = q_map_picture(d.q_map(), d.row, d.col, self.pending.pose[3])
        self.q_map_pub.publish(numpy_to_image(picture, "rgb8", to_time_msg(obs.stamp_ns * 1e-9), names.WORLD_FRAME))

    def _publish_metrics(self, d: Decision, mask_cells: int = -1) -> None:
        stats = self.last_stats
        values = {
            "attempt": self.counts["attempts"], "actions": self.actions, "pushes": self.counts["pushes"],
            "success_rate_50": self.successes.rate(50), "success_rate_200": self.successes.rate(200),
            "success_rate_all": self.successes.rate(), "epsilon": self.agent.current_epsilon(),
            "loss": self.last_loss, "replay_loss": stats.replay_loss if stats else math.nan,
            "replay_size": len(self.agent.memory), "replay": self.agent.config.replay,
            "decision_ms": d.decision_ms, "update_ms": stats.update_ms if stats else math.nan,
            "mode": "eval" if self.agent.eval_mode else "train", "steps": self.agent.steps,
            "rejected": self.counts["rejected"], "timeouts": self.counts["timeouts"],
            "lost_states": self.counts["lost_states"], "target_shape": self._target(),
            "target_mask_cells": mask_cells,
        }
        status = DiagnosticStatus(name="policy_node", hardware_id="policy_node", message=self.phase)
        status.level = DiagnosticStatus.WARN if self.counts["timeouts"] or self.counts["lost_states"] else DiagnosticStatus.OK
        status.values = [KeyValue(key=k, value=(f"{v:.6g}" if isinstance(v, float) else str(v))) for k, v in values.items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self.metrics_pub.publish(array)

    def on_shutdown(self) -> None:
        """Called by run_node on the way out: final checkpoint and tables."""
        try:
            if self.successes.outcomes:
                write_metrics_csv(self.run_dir / "metrics.csv", self._algo(), self.successes.outcomes, self._p("metrics_block"))
            if self.actions:
                self.save_checkpoint()
        finally:
            self.attempt_log.close()


def main(args=None) -> int:
    return run_node(PolicyNode, args, __doc__)


if __name__ == "__main__":
    raise SystemExit(main())
