"""policy_node: online DQN push/grasp over DDS (see msgs_doc/policy_node.md).

The loop (policy_node.loop, ROS-free): heightmap pair s -> decide -> command -> outcome -> the first
heightmap pair stamped at or after the outcome (s') -> decide on s' and send that command at once (the
sim executes it while we train) -> learn from (s, a, r, s') -> repeat. This module only translates
messages, keeps the run directory and watches the clock.

Every cell is a `CellPort` (policy_node.cell_port: its topics and its own `CellLoop`). A fleet (`cells`
set: a count or a list of namespaces) shares one agent and replay memory; its batched decisions, learner
thread and run record are policy_node.fleet_side's `FleetSide`. Without `cells` the node serves the one cell of
its own namespace, as it always has, with a learner thread of its own (policy_node.learner): it decides on s'
and sends the command while the learner trains, so no decision waits on an update.

Such a node also serves /policy/get_action_candidates (policy_node.service_port over policy_node.serving): its
ranked actions for a state. With `drive_cell` false it sends no command of its own and learns from the outcomes
an external executor reports for the candidates it served.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import MapMetaData
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from sensor_msgs.msg import Image

from cell_contract import names
from cell_contract.files import atomic_write_json
from cell_contract.grid import HeightmapGrid
from cell_contract.listeners import ListenerGate
from cell_contract.node_main import run_node
from cell_contract.outcome import from_action_outcome, from_status
from cell_contract.params import check_choice, declare, declare_workspace
from cell_contract.sim_time import to_nanoseconds

from . import parameters as table
from .agent import CheckpointError, EpsilonSchedule, start_agent
from .attempt_log import RunRecord, metrics_values
from .cell_port import CellPort
from .checkpoint import start_source
from .conditioning import Conditioning
from .fleet_side import FleetSide
from .learner import Learner
from .loop import (COUNTERS, DONE, WAIT_DECISION, WAIT_NEXT_STATE, WAIT_OUTCOME, WAIT_SIM, WAIT_STATE, OnlineLoop,
                   Pending, Step)
from .serving import OutcomeFilter, ServedLearning, model_label
from .state import Observation

try:
    from .service_port import ServicePort
except ImportError:  # grasp_cell_interfaces is built at `make` (interfaces/build_interfaces.py)
    ServicePort = None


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
        for row in table.LEARNER_PARAMETERS:
            declare(self, *row)
        try:
            namespaces = names.cell_namespaces(self._p("cells") or [])
        except (TypeError, ValueError) as error:
            raise SystemExit(f"policy_node: bad cells parameter: {error}") from None
        self.fleet = bool(namespaces)
        config = table.agent_config({k: self._p(k) for k in table.AGENT_KEYS + ("identifier",)})
        try:
            self.agent, extra = start_agent(config, self.checkpoint_dir, bool(self._p("resume")),
                                            self._p("init_checkpoint"), self.get_logger())
        except CheckpointError as error:
            raise SystemExit(f"policy_node: {error}") from None
        self.agent.eval_mode = bool(self._p("eval"))
        # a learner thread trains (a fleet's and a single cell's alike), so no decision waits on an update
        self.loop = OnlineLoop(self.agent, avoid_repeats=bool(self._p("avoid_repeats")), defer_decisions=self.fleet,
                               log=self._log, learn_in_loop=False)
        self.conditioning = Conditioning(self, self.agent.config.use_target_mask)
        if self._p("hindsight"):
            self.loop.relabel = self.conditioning.relabel
        grid = HeightmapGrid(workspace, self._p("resolution"))
        self.listeners = ListenerGate(self)
        self.ports = [CellPort(self, ns, grid, self._p("max_attempts"), self.listeners) for ns in (namespaces or [""])]
        if self.fleet:
            self.fleet_side = FleetSide(
                self, self.ports, self.loop, extra, run_dir=self.run_dir, metrics_block=self._p("metrics_block"),
                algo_name=self._p("algo_name"), updates_per_attempt=self._p("updates_per_attempt"),
                learner_backlog=self._p("learner_backlog"), dispatch=self._dispatch, log=self._log,
                publish_metrics=self._publish_learnt, checkpoint_every=lambda: self._p("checkpoint_every"))
        else:
            self.cell = self.ports[0].cell
            self.cell.counts.update({k: int(extra.get(k, 0)) for k in COUNTERS})
            self.cell.actions = int(extra.get("actions", 0))
            self.run = RunRecord(self.run_dir, self.agent, self.cell, self._p("metrics_block"), self._p("algo_name"),
                                 resumed=bool(extra), log=self._log)
            self.agent.start_acting_copy()  # decisions read a copy the learner refreshes after each update
            self.learner = Learner(self.loop, self._p("updates_per_attempt"), self._on_learnt,
                                   max_backlog=self._p("learner_backlog"), log=self._log)
        self.drive = bool(self._p("drive_cell")) or self.fleet
        self.outcomes = OutcomeFilter()  # the sim publishes each outcome on two topics
        self.served = None if self.drive else ServedLearning(self.loop, self.cell)
        self.service = self._start_service(start_source(self.checkpoint_dir, bool(self._p("resume")),
                                                        self._p("init_checkpoint")))
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        self.create_timer(0.25, self._watchdog)
        attempts = self.fleet_side.record.attempts_total if self.fleet else self.cell.counts["attempts"]
        serving = f"{len(self.ports)} cells ({', '.join(p.namespace for p in self.ports)}), " if self.fleet else ""
        self.get_logger().info(
            f"policy ready: {serving}replay {self.agent.config.replay}, {'eval' if self.agent.eval_mode else 'train'}, "
            f"device {self.agent.device}, {attempts} attempts so far, run_dir {self.run_dir}")
        self.conditioning.describe()

    # --- parameters ------------------------------------------------------------------------
    def _p(self, name: str):
        return self.get_parameter(name).value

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
        if "updates_per_attempt" in values:
            (self.fleet_side.learner if self.fleet else self.learner).ratio = float(values["updates_per_attempt"])
        if "target_shape" in values or "identifier" in values:
            self.conditioning.describe()

    def _start_service(self, source):
        if self.fleet or ServicePort is None:
            self.get_logger().warn(f"no {names.GET_ACTION_CANDIDATES} service: " + (
                "a fleet's learner serves its cells' own loops" if self.fleet else
                "grasp_cell_interfaces is not importable (pip installs: run "
                "`.venv/bin/python interfaces/build_interfaces.py`)"))
            return None
        label, updates_at_start = model_label(source), self.agent.updates

        def model() -> str:
            learnt = self.agent.updates - updates_at_start
            return label if self.agent.eval_mode else f"{label}, {learnt} updates learnt since"
        return ServicePort(self, self.ports[0], model, self._p("service_queue_depth"),
                           self.served.served.add if self.served else (lambda ranking: None),
                           lambda msg: self._on_action_outcome(self.ports[0], msg))

    # --- inputs ----------------------------------------------------------------------------
    def _on_metadata(self, port: CellPort, msg: MapMetaData) -> None:
        if port.take_grid(msg, self.loop):
            self._after_loop(port)

    def _on_image(self, port: CellPort, kind: str, msg: Image) -> None:
        stamp = to_nanoseconds(msg.header.stamp)
        pair = port.pairs.offer(kind, stamp, msg)
        if pair is not None:
            observation = port.observation(*pair, stamp)
            if observation is None:
                return
            observation = self.conditioning.condition(observation)
            if self.loop.clock_went_back(port.cell, observation):
                self._cell_restarted(port, observation, "the cell restarted")
                return
            if self.served is not None:  # an external executor drives the cell: s' of its last action, if it waits
                step = self.served.on_state(observation, self.conditioning.target())
                if step is not None:
                    self._learn_and_record(port, step)
                return
            if port.cell.phase == WAIT_STATE and self._first_decision_held(port):
                port.cell.latest = observation  # decided on by the watchdog once the Q-map listeners listen
                return
            self._handle(port, self.loop.on_state(port.cell, observation, self.conditioning.target()))

    def _cell_restarted(self, port: CellPort, first: Observation | None, how: str) -> None:
        """The cell came back (a restarted sim: its clock went back) with a command of its old life in flight: that
        command, its outcome and its s' are forgotten, or the step is learnt without s'; act on `first`, its first
        heightmap (None: the one still to come)."""
        cell = port.cell
        # throttled: a publisher of hostile stamps (old, or at the end of time) can make every state look like one
        self.get_logger().warn(f"{port.prefix}{how} during a {cell.pending.decision.primitive}: acting on its "
                               "first heightmap", throttle_duration_sec=5.0)
        cell.latest = first  # without one, the killed sim's last frame is not kept: its scene is gone
        if first is None:
            port.pairs.clear()
        if cell.phase == WAIT_NEXT_STATE:
            self._handle(port, self.loop.state_lost(cell, self.conditioning.target()))
            if first is not None and cell.phase == WAIT_STATE and cell.pending is None:
                self._handle(port, self.loop.act(cell, first))
        else:
            self._handle(port, self.loop.outcome_timeout(cell))

    def _on_outcome(self, port: CellPort, msg: DiagnosticArray) -> None:
        stamp = to_nanoseconds(msg.header.stamp)
        for status in msg.status:
            try:
                outcome = from_status(status, stamp)
            except ValueError as error:
                self.get_logger().warn(f"ignoring malformed outcome: {error}", throttle_duration_sec=5.0)
                continue
            self._take_outcome(port, outcome, None)

    def _on_action_outcome(self, port: CellPort, msg) -> None:
        try:
            outcome, command_stamp = from_action_outcome(msg)
        except ValueError as error:
            self.get_logger().warn(f"ignoring malformed {names.ACTION_OUTCOME}: {error}", throttle_duration_sec=5.0)
            return
        self._take_outcome(port, outcome, command_stamp)

    def _take_outcome(self, port: CellPort, outcome, command_stamp: int | None) -> None:
        """An outcome from either topic, once; `command_stamp`: the typed one's (the state its command was chosen on)."""
        if not self.outcomes.first_time(outcome, names.OUTCOME if command_stamp is None else names.ACTION_OUTCOME):
            return
        self.conditioning.on_outcome_target(outcome.target_shape)
        if self.served is not None:
            steps, warning = self.served.on_outcome(outcome, command_stamp, self.conditioning.target())
            for step in steps:
                self._learn_and_record(port, step)
        else:
            step, warning = self.loop.on_outcome(port.cell, outcome, self.conditioning.target())
        if warning:
            self.get_logger().warn(f"{port.prefix}{warning}", throttle_duration_sec=5.0)
        if self.served is None:
            self._handle(port, step)

    # --- the loop's results ----------------------------------------------------------------
    def _handle(self, port: CellPort, result: Pending | Step | None) -> None:
        """Send a new command; for a completed step first send the next one, then learn and record (even when
        the send raises)."""
        if isinstance(result, Pending):
            self._dispatch(port, result)
        elif isinstance(result, Step):
            try:
                if result.next_pending is not None:
                    self._dispatch(port, result.next_pending)  # the sim starts on it while we train below
            finally:
                # a stop shuts the context down under a running callback, and the dispatch then raises: the
                # step just completed is counted already, so it is still learnt and recorded (the final
                # checkpoint would otherwise count an attempt its replay memory does not hold)
                self._learn_and_record(port, result)
        self._after_loop(port)

    def _learn_and_record(self, port: CellPort, step: Step) -> None:
        """Hand the step to the learner thread, which learns it and writes its row (`_on_learnt`)."""
        if self.fleet:
            if port.cell.awaiting is not step:  # else it goes to the learner with its s' decision
                self.fleet_side.submit(port, step)
            return
        self.learner.submit(port.label, step)

    def _on_learnt(self, label: str, step: Step) -> None:
        """One cell, on the learner thread: the step's row, metrics and checkpoints."""
        port = self.ports[0]
        port.note_learnt(step)
        self._record(port, step)

    def _after_loop(self, port: CellPort) -> None:
        if self.fleet:
            self.fleet_side.after_loop(port)

    def _dispatch(self, port: CellPort, pending: Pending) -> None:
        self._send(port)
        port.publish_q_map(pending)

    def _first_decision_held(self, port: CellPort) -> bool:
        return port.holds_first_decision(self._p("q_map_listeners"), self._p("q_map_listeners_timeout"))

    def _send(self, port: CellPort) -> None:
        if port.send(self._p("command_listeners"), self.fleet):
            self.loop.sent(port.cell)

    def _record(self, port: CellPort, step: Step) -> None:
        self.run.record(step, f"{time.time():.3f}")
        # the files first: a stop can shut the context down between the check in _publish_learnt and its publish
        self.run.after_attempt(step, self._p("checkpoint_every"))
        self._publish_learnt(port, step)

    def _log(self, text: str) -> None:
        if rclpy.ok():
            self.get_logger().info(text)
        else:  # during shutdown the ROS logger can no longer publish
            print(f"[policy_node] {text}", file=sys.stderr, flush=True)

    # --- time-outs and re-synchronisation --------------------------------------------------
    def _watchdog(self) -> None:
        failure = (self.fleet_side.record if self.fleet else self.run).failure
        if failure is not None:
            # a run that cannot write would learn what no resume keeps: stop, with the last checkpoint whole
            self.get_logger().error(f"stopping: cannot write the run directory ({failure}); free space and resume "
                                    f"from {self.checkpoint_dir}")
            raise SystemExit(1)
        for port in self.ports:
            self._watch(port)

    def _watch(self, port: CellPort) -> None:
        cell, waited = port.cell, port.cell.waited()
        prefix = port.prefix
        if self.served is not None:  # an external executor drives the cell: only s' can be overdue
            if cell.phase == WAIT_NEXT_STATE and waited > self._p("state_timeout"):
                self.get_logger().warn(f"no heightmap at/after the outcome after {waited:.0f} s: learning without s'")
                self._learn_and_record(port, self.served.state_timeout(self.conditioning.target()))
            return
        if cell.phase == WAIT_SIM and cell.pending is not None:
            self._send(port)
        elif cell.phase == WAIT_OUTCOME and waited > self._p("outcome_timeout"):
            self.get_logger().warn(f"{prefix}no outcome for {cell.pending.decision.primitive} after {waited:.0f} s: "
                                   f"re-synchronising ({port.describe_nodes()})")
            self._handle(port, self.loop.outcome_timeout(cell))
        elif cell.phase == WAIT_OUTCOME and self.fleet and port.sim_gone():
            self.get_logger().warn(f"{prefix}its sim left during a {cell.pending.decision.primitive}: waiting for "
                                   "the cell to come back")
            self._handle(port, self.loop.outcome_timeout(cell))
        elif cell.phase in (WAIT_OUTCOME, WAIT_NEXT_STATE) and self.fleet and port.sim_replaced():
            # a killed sim's subscription lingers until its DDS lease ends, and a young sim's clock may not
            # have gone back far enough to show in the stamps: the new sim's subscription shows the restart
            self._cell_restarted(port, None, "a new sim joined: the cell restarted")
        elif cell.phase == WAIT_NEXT_STATE and waited > self._p("state_timeout"):
            self.get_logger().warn(f"{prefix}no heightmap at/after the outcome after {waited:.0f} s: learning without s' "
                                   f"({port.describe_nodes()})")
            self._handle(port, self.loop.state_lost(cell, self.conditioning.target()))
        elif cell.phase == DONE and not cell.finished():  # max_attempts was raised at runtime
            cell.set_phase(WAIT_STATE)
        elif cell.phase == WAIT_DECISION:
            self.fleet_side.decide_soon()
        elif cell.phase == WAIT_STATE:
            if cell.latest is not None and cell.pending is None and waited > 1.0:
                if not self._first_decision_held(port):  # e.g. after a busy rejection, or a first decision held
                    self._handle(port, self.loop.act(cell, cell.latest))
            else:
                port.request_frame(self._p("request_frame_after"), waited)

    # --- outputs ---------------------------------------------------------------------------
    def _publish_learnt(self, port: CellPort, step: Step) -> None:
        if rclpy.ok():  # the steps learnt during shutdown have no one to tell
            mask = step.pending.state.mask
            self._publish_metrics(port, step, int(mask.sum()) if mask is not None else -1)

    def _publish_metrics(self, port: CellPort, step: Step, mask_cells: int) -> None:
        values = metrics_values(port.cell, self.agent, (self.fleet_side.record if self.fleet else self.run).successes,
                                step.pending.decision, port.last_stats, port.last_loss, step.target, mask_cells)
        values.update(port.liveliness_values())
        if self.fleet:
            values.update(self.fleet_side.metrics(port))
        else:
            values.update({f"learner_{k}": v for k, v in self.learner.stats().items()})
        port.publish_metrics(values)

    def on_shutdown(self) -> None:
        """Called by run_node on the way out: final checkpoint and tables."""
        if self.fleet:
            self._write_learner_stats(self.fleet_side.close(self.conditioning.target()))
            return
        cell = self.cell
        if cell.phase == WAIT_NEXT_STATE:  # executed, s' not in yet (the sim stopped first): learnt without it
            target = self.conditioning.target()
            lost = self.served.state_timeout(target) if self.served else self.loop.state_lost(cell, target)
            self.learner.submit(self.ports[0].label, lost)
        if self.learner.close():  # learns what is queued first
            self.run.close()
        else:  # a checkpoint taken under a running update could hold half of it: the last periodic one stands
            self._log("learner: still learning after its drain timeout: no final checkpoint or metrics.csv block")
        self._write_learner_stats(self.learner.stats())

    def _write_learner_stats(self, stats: dict) -> None:
        """The learner's figures (the replay ratio reached, its backlog) in the log and in run_dir/learner.json."""
        self._log(f"learner: {stats}")
        if not self.agent.eval_mode:
            try:
                atomic_write_json(self.run_dir / names.LEARNER_FILE, stats)
            except OSError as error:
                self._log(f"learner: cannot write {names.LEARNER_FILE}: {error}")


def main(args=None) -> int:
    return run_node(PolicyNode, args, __doc__)


if __name__ == "__main__":
    raise SystemExit(main())
