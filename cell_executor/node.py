"""cell_executor: drives a cell through the policy's service, as a real cell's integration does.

Each cycle: ask `/policy/get_action_candidates` for the latest state (the allowed primitives, `top_k`
candidates), check the candidates in turn against the executor's own safety limits (cell_executor.limits: the
workspace box, `max_height`, `allowed_primitives`, a top-down pose in the world frame) and skip those outside,
execute the first one within them, wait for its outcome and for the next state (a heightmap stamped at or after
the outcome), and ask again. Here "execute" means forwarding the candidate's pose, stamp untouched, to the sim's
primitive command topic (`/grasp_cell/cmd/grasp` or `/grasp_cell/cmd/push`); on a real cell this is where MoveIt
or ros2_control plans and runs the grasp or push (docs/real-cell.md).

One typed outcome per command: the sim publishes the outcome of what it executes (both forms), so this node
publishes `/grasp_cell/action_outcome` only for the candidates it refuses itself (`report_refusals`), which the
policy learns as rejections. A service that is missing or does not answer, a refusal, no candidates, a sim that
answers "busy" or no outcome: logged, tried again after a back-off (`backoff_initial` doubling to `backoff_max`);
the node keeps running.
`cell_executor --ros-args -p top_k:=3` (or `python -m cell_executor.node ...`); parameters in msgs_doc/cell_executor.md.
"""

from __future__ import annotations

import math
import time

from geometry_msgs.msg import PoseStamped
from grasp_cell_interfaces.msg import ActionOutcome
from grasp_cell_interfaces.srv import GetActionCandidates
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from sensor_msgs.msg import Image

from cell_contract import names
from cell_contract.geometry import quaternion_problem, quaternion_to_yaw
from cell_contract.listeners import ListenerGate
from cell_contract.node_main import run_node
from cell_contract.outcome import Outcome, from_action_outcome, is_busy, to_action_outcome
from cell_contract.params import WORKSPACE_PARAMETERS, declare, declare_workspace, workspace_from
from cell_contract.qos import EVENT_QUEUE_DEPTH, event_qos, stream_qos
from cell_contract.sim_time import to_nanoseconds

from .limits import Backoff, Pose, SafetyLimits, first_allowed

ASK, WAIT_ANSWER, WAIT_OUTCOME, WAIT_STATE, DONE = "ask", "wait_answer", "wait_outcome", "wait_state", "done"
TICK_S = 0.05
STALE_RETRY_S = 0.2  # the policy answered on the state before the awaited one: it has not had s' yet
POSITION_TOLERANCE_M = 1e-4  # an outcome's command against the one sent (the sim echoes it as float64)


def pose_of(candidate) -> Pose:
    p, o = candidate.pose.pose.position, candidate.pose.pose.orientation
    return Pose(candidate.primitive, candidate.pose.header.frame_id, p.x, p.y, p.z, (o.x, o.y, o.z, o.w))


class CellExecutor(Node):
    """Asks the policy, checks, executes (forwards to the sim), waits for the outcome and the next state."""

    def __init__(self):
        super().__init__("cell_executor")
        declare_workspace(self, "the box a commanded position must lie in", read_only=False)
        declare(self, "max_height", 0.3, "the highest z a primitive may be commanded at (metres in world_frame)",
                -2.0, 2.0)
        declare(self, "allowed_primitives", "grasp,push", "comma-separated primitives the cell may execute "
                "(asked of the policy, and checked)")
        declare(self, "world_frame", names.WORLD_FRAME, "the frame every executed pose must be in")
        declare(self, "top_k", 3, "candidates asked for, best first; the first within the limits is executed", 1, 32)
        declare(self, "report_refusals", True, "publish a rejected ActionOutcome for each candidate refused by "
                "the limits, so the policy learns it")
        declare(self, "service_timeout", 30.0, "seconds to wait for the service's answer", 0.1, 3600.0)
        declare(self, "outcome_timeout", 120.0, "seconds to wait for an executed command's outcome", 0.1, 3600.0)
        declare(self, "state_timeout", 10.0, "seconds to wait for the heightmap after an outcome before asking "
                "on what the policy has", 0.1, 3600.0)
        declare(self, "backoff_initial", 0.5, "seconds before the first retry after a failure", 0.01, 600.0)
        declare(self, "backoff_max", 5.0, "the longest back-off, seconds", 0.01, 3600.0)
        declare(self, "max_attempts", 0, "stop after this many executed grasps (0 = never)", 0, 10**9)
        declare(self, "command_listeners", 1, "command only once this many subscribers listen to the command "
                "topic (the sim, plus e.g. a bag recorder)", 1, 64, read_only=True)
        self.limits = self._limits({})
        self.backoff = Backoff(self._p("backoff_initial"), self._p("backoff_max"))
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self.client = self.create_client(GetActionCandidates, names.GET_ACTION_CANDIDATES)
        command_qos = stream_qos(EVENT_QUEUE_DEPTH)
        self.command_pubs = {"grasp": self.create_publisher(PoseStamped, names.GRASP_COMMAND, command_qos),
                             "push": self.create_publisher(PoseStamped, names.PUSH_COMMAND, command_qos)}
        self.refusal_pub = self.create_publisher(ActionOutcome, names.ACTION_OUTCOME, event_qos())
        self.listeners = ListenerGate(self)
        self.create_subscription(ActionOutcome, names.ACTION_OUTCOME, self._on_outcome, stream_qos(EVENT_QUEUE_DEPTH))
        self.create_subscription(Image, names.HEIGHTMAP_DEPTH, self._on_heightmap, stream_qos())

        self.phase, self.retry_at, self.since = ASK, 0.0, time.monotonic()
        self.future = None
        self.command: PoseStamped | None = None  # the command in flight, as sent
        self.command_primitive = ""
        self.awaited_stamp_ns = 0  # the next state: a heightmap stamped at or after this
        self.latest_stamp_ns = -1
        self.counts = {"requests": 0, "refused_by_service": 0, "skipped": 0, "executed": 0, "grasps": 0,
                       "rejected_by_cell": 0, "busy": 0, "timeouts": 0}
        self.create_timer(TICK_S, self._tick)
        self.get_logger().info(f"executor ready: primitives {', '.join(self.limits.primitives)}, box "
                               f"{self.limits.box}, max_height {self.limits.max_height}")

    # --- parameters ------------------------------------------------------------------------
    def _p(self, name: str):
        return self.get_parameter(name).value

    def _limits(self, changes: dict) -> SafetyLimits:
        value = lambda name: changes.get(name, self._p(name))  # noqa: E731
        primitives = tuple(p.strip() for p in str(value("allowed_primitives")).split(",") if p.strip())
        return SafetyLimits(workspace_from({n: value(n) for n in WORKSPACE_PARAMETERS}), float(value("max_height")),
                            primitives, str(value("world_frame")))

    def _on_set_parameters(self, parameters) -> SetParametersResult:
        changes = {p.name: p.value for p in parameters}
        try:
            limits = self._limits(changes)
            backoff = Backoff(changes.get("backoff_initial", self._p("backoff_initial")),
                              changes.get("backoff_max", self._p("backoff_max")))
        except (ValueError, TypeError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        self.limits, self.backoff = limits, backoff
        if "max_attempts" in changes and self.phase == DONE:
            self._enter(ASK)  # a raised limit: go on
        return SetParametersResult(successful=True)

    # --- the cycle -------------------------------------------------------------------------
    def _enter(self, phase: str, delay: float = 0.0) -> None:
        self.phase, self.since, self.retry_at = phase, time.monotonic(), time.monotonic() + delay

    def _retry(self, why: str) -> None:
        delay = self.backoff.next_delay()
        self.get_logger().warn(f"{why}; asking again in {delay:.1f} s", throttle_duration_sec=5.0)
        self._enter(ASK, delay)

    def _tick(self) -> None:
        now, waited = time.monotonic(), time.monotonic() - self.since
        if self.phase == ASK and now >= self.retry_at:
            self._ask()
        elif self.phase == WAIT_ANSWER and waited > self._p("service_timeout"):
            self.client.remove_pending_request(self.future)
            self.counts["timeouts"] += 1
            self._retry(f"{names.GET_ACTION_CANDIDATES} did not answer in {self._p('service_timeout')} s")
        elif self.phase == WAIT_OUTCOME and waited > self._p("outcome_timeout"):
            self.counts["timeouts"] += 1
            self._retry(f"no outcome for the {self.command_primitive} sent {waited:.0f} s ago")
        elif self.phase == WAIT_STATE:
            if self.latest_stamp_ns >= self.awaited_stamp_ns:
                self._enter(ASK)
            elif waited > self._p("state_timeout"):
                self.get_logger().warn(f"no heightmap stamped at or after the outcome in {waited:.0f} s; asking on "
                                       "what the policy has", throttle_duration_sec=5.0)
                self.awaited_stamp_ns = 0
                self._enter(ASK)

    def _ask(self) -> None:
        if not self.client.service_is_ready():
            self._retry(f"{names.GET_ACTION_CANDIDATES} is not offered (is policy_node running with "
                        "grasp_cell_interfaces?)")
            return
        minimum = self._p("command_listeners")
        if not all(self.listeners.ready(self.command_pubs[p], minimum, names.SIM_NODE) for p in self.limits.primitives):
            self._enter(ASK, STALE_RETRY_S)  # a command nobody hears yet would be lost: ask once the cell listens
            return
        request = GetActionCandidates.Request(primitives=list(self.limits.primitives), top_k=int(self._p("top_k")))
        self.counts["requests"] += 1
        self.future = self.client.call_async(request)
        self.future.add_done_callback(self._on_answer)
        self._enter(WAIT_ANSWER)

    def _on_answer(self, future) -> None:
        if future is not self.future or self.phase != WAIT_ANSWER:
            return  # answered after its time-out
        try:
            response = future.result()
        except Exception as error:  # noqa: BLE001 - a failed call is retried like any other failure
            self._retry(f"{names.GET_ACTION_CANDIDATES} failed: {type(error).__name__}: {error}")
            return
        if response is None or not response.success:
            self.counts["refused_by_service"] += 1
            self._retry(f"the policy refused: {response.message if response else 'no response'}")
            return
        if to_nanoseconds(response.state_stamp) < self.awaited_stamp_ns:
            self._enter(ASK, STALE_RETRY_S)  # answered on s: the policy has not had s' yet
            return
        if not response.candidates:
            self._retry(f"no candidates ({response.message or 'none'})")
            return
        chosen, skipped = first_allowed([pose_of(c) for c in response.candidates], self.limits)
        for index, reason in skipped:
            self._refuse(response.candidates[index], reason)
        if chosen is None:
            self._retry(f"all {len(response.candidates)} candidates are outside the limits")
            return
        self._execute(response.candidates[chosen])

    def _refuse(self, candidate, reason: str) -> None:
        self.counts["skipped"] += 1
        p = candidate.pose.pose.position
        self.get_logger().warn(f"skipped {candidate.primitive} at ({p.x:.3f}, {p.y:.3f}, {p.z:.3f}): {reason}")
        if not self._p("report_refusals"):
            return
        quaternion = pose_of(candidate).quaternion
        yaw = math.nan if quaternion_problem(*quaternion) else quaternion_to_yaw(*quaternion)
        state_ns = to_nanoseconds(candidate.pose.header.stamp)
        outcome = Outcome(candidate.primitive, False, f"refused by cell_executor: {reason}", x=p.x, y=p.y, z=p.z,
                          yaw=yaw, stamp_ns=state_ns)  # nothing moved: the state it was chosen on is the state after
        self.refusal_pub.publish(to_action_outcome(outcome, state_ns, self.limits.world_frame))

    def _execute(self, candidate) -> None:
        """Forward the candidate to the cell's primitive (a real cell: MoveIt / ros2_control executes it here)."""
        self.command, self.command_primitive = candidate.pose, candidate.primitive
        self.command_pubs[candidate.primitive].publish(candidate.pose)
        self._enter(WAIT_OUTCOME)

    def _on_outcome(self, msg: ActionOutcome) -> None:
        if self.phase != WAIT_OUTCOME or self.command is None:
            return  # not waiting: an older outcome (the sim keeps its last 20) or one of our own refusals
        try:
            outcome, command_stamp_ns = from_action_outcome(msg)
        except ValueError as error:
            self.get_logger().warn(f"ignoring malformed {names.ACTION_OUTCOME}: {error}", throttle_duration_sec=5.0)
            return
        sent = self.command.pose.position
        if (command_stamp_ns != to_nanoseconds(self.command.header.stamp) or outcome.primitive != self.command_primitive
                or abs(outcome.x - sent.x) > POSITION_TOLERANCE_M or abs(outcome.y - sent.y) > POSITION_TOLERANCE_M):
            return  # another command's
        self.command = None
        if not outcome.executed:
            self.counts["busy" if is_busy(outcome.message) else "rejected_by_cell"] += 1
            self._retry(f"the cell rejected the {outcome.primitive}: {outcome.message}")
            return
        self.backoff.reset()
        self.counts["executed"] += 1
        self.counts["grasps"] += outcome.primitive == "grasp"
        self.awaited_stamp_ns = outcome.stamp_ns
        limit = self._p("max_attempts")
        if 0 < limit <= self.counts["grasps"]:
            self.get_logger().info(f"max_attempts {limit} reached: stopping ({self.counts})")
            self._enter(DONE)
            return
        self._enter(WAIT_STATE)

    def _on_heightmap(self, msg: Image) -> None:
        self.latest_stamp_ns = max(self.latest_stamp_ns, to_nanoseconds(msg.header.stamp))
        if self.phase == WAIT_STATE and self.latest_stamp_ns >= self.awaited_stamp_ns:
            self._enter(ASK)
            self._ask()  # at once, not at the next tick: the policy takes this heightmap before the request


    def on_shutdown(self) -> None:
        self.get_logger().info(f"stopped: {self.counts}")


def main(args=None) -> int:
    return run_node(CellExecutor, args, __doc__)


if __name__ == "__main__":
    main()
