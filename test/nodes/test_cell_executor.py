"""cell_executor over real DDS, between a real policy_node (frozen, `drive_cell:=false`) and this process, which
plays the sim and heightmap_node (named grasp_sim_node, as the executor waits for the sim to listen): it waits out
a missing service, refuses candidates outside its workspace box (each one reported as a rejected typed outcome,
no command), forwards one inside to the sim's command topic with the state's stamp, waits for its outcome and the
next state before asking again, and asks again after a busy rejection. Limits that make no sense are refused
at `ros2 param set`."""

from geometry_msgs.msg import PoseStamped
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from grasp_cell_interfaces.msg import ActionOutcome
from nav_msgs.msg import MapMetaData
from sensor_msgs.msg import Image

from cell_contract import names
from cell_contract.geometry import quaternion_to_yaw
from cell_contract.grid import HeightmapGrid, Workspace
from cell_contract.images import numpy_to_image
from cell_contract.messages import grid_to_metadata
from cell_contract.outcome import BUSY_MESSAGE, Outcome, to_action_outcome
from cell_contract.sim_time import to_nanoseconds, to_time_msg
from node_process import node_process
from heightmap_scenes import one_block
from ros_probe import RosProbe

GRID = HeightmapGrid(Workspace(), 0.014)  # 32 x 32: column c at x = 0.276 + (c + 0.5) * 0.014
BOX_X_MAX = 0.5  # the executor's box ends at column 16
EXECUTOR = {"workspace_x_max": BOX_X_MAX, "allowed_primitives": "grasp", "top_k": 3, "backoff_initial": 0.2,
            "backoff_max": 1.0}
POLICY = {"threads": 1, "learn_threads": 1, "request_frame_after": 0.0, "eval": "true", "drive_cell": "false",
          "network": "narrow", "resolution": GRID.resolution}
S = 1_000_000_000


def block_at(col: int, radius: int = 3):
    return one_block(GRID, (16, col), radius)


class Cell:
    """The test's side: heightmaps out, commands in, the sim's typed outcomes out."""

    def __init__(self, probe: RosProbe):
        self.probe = probe
        self.color_pub = probe.publisher(names.HEIGHTMAP_COLOR, Image)
        self.depth_pub = probe.publisher(names.HEIGHTMAP_DEPTH, Image)
        probe.publisher(names.HEIGHTMAP_METADATA, MapMetaData, latched=True).publish(grid_to_metadata(GRID))
        self.outcome_pub = probe.publisher(names.ACTION_OUTCOME, ActionOutcome)
        probe.subscribe(names.GRASP_COMMAND, PoseStamped)
        probe.subscribe(names.PUSH_COMMAND, PoseStamped)
        probe.subscribe(names.ACTION_OUTCOME, ActionOutcome)

    def commands(self):
        return self.probe.messages[names.GRASP_COMMAND]

    def refusals(self):
        return [m for m in self.probe.messages[names.ACTION_OUTCOME] if not m.executed]

    def publish_state(self, col: int, stamp_ns: int) -> None:
        color, depth = block_at(col)
        stamp = to_time_msg(stamp_ns * 1e-9)
        self.depth_pub.publish(numpy_to_image(depth, "32FC1", stamp, names.WORLD_FRAME))
        self.color_pub.publish(numpy_to_image(color, "rgb8", stamp, names.WORLD_FRAME))

    def until(self, predicate, col: int, stamp_ns: int, timeout: float = 60.0) -> bool:
        """Wait for `predicate`, offering the state again each second (a heightmap a reader had not matched yet
        is lost; the same stamp twice is one state)."""
        for _ in range(int(timeout)):
            self.publish_state(col, stamp_ns)
            if self.probe.wait_for(predicate, 1.0):
                return True
        return False

    def report(self, command: PoseStamped, stamp_ns: int, executed=True, message="executed") -> None:
        p, o = command.pose.position, command.pose.orientation
        outcome = Outcome("grasp", executed, message, x=p.x, y=p.y, z=p.z, yaw=quaternion_to_yaw(o.x, o.y, o.z, o.w),
                          stamp_ns=stamp_ns, attempt=1)
        self.outcome_pub.publish(to_action_outcome(outcome, to_nanoseconds(command.header.stamp)))


def set_parameter(probe: RosProbe, name: str, value):
    client = probe.node.create_client(SetParameters, "/cell_executor/set_parameters")
    assert client.wait_for_service(timeout_sec=60)
    future = client.call_async(SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()]))
    assert probe.wait_for(future.done, 30)
    return future.result().results[0]


def test_the_executor_refuses_what_is_outside_its_box_executes_the_rest_and_waits_for_each_next_state(tmp_path):
    executor_log, policy_log = tmp_path / "executor.log", tmp_path / "policy.log"
    probe = RosProbe(names.SIM_NODE)
    try:
        cell = Cell(probe)
        with node_process("cell_executor.node", params=EXECUTOR, log_path=executor_log) as executor:
            # no policy yet: the executor waits, retrying, and keeps running
            assert probe.wait_for(lambda: "is not offered" in executor_log.read_text(), 60), executor_log.read_text()
            for name, value in (("allowed_primitives", "grasp,lift"), ("workspace_x_max", 0.2)):
                result = set_parameter(probe, name, value)
                assert not result.successful and result.reason, (name, result)
            with node_process("policy_node.node", params=dict(POLICY, run_dir=str(tmp_path / "run")),
                              log_path=policy_log) as policy:
                assert probe.wait_for(lambda: cell.depth_pub.get_subscription_count() >= 2, 90), \
                    policy_log.read_text()[-2000:]
                probe.spin(1.5)

                # the only object lies outside the box: every candidate refused and reported, nothing commanded
                outside = 24  # x from 0.583
                assert cell.until(lambda: len(cell.refusals()) >= 4, outside, 1 * S), executor_log.read_text()[-3000:]
                assert not cell.commands(), "a candidate outside the box was commanded"
                for refusal in cell.refusals():
                    assert "outside the workspace box" in refusal.message
                    assert refusal.command.pose.position.x >= BOX_X_MAX
                    assert to_nanoseconds(refusal.command.header.stamp) == 1 * S  # the state it was chosen on

                # an object inside: commanded as the policy ranked it, with the state's stamp
                inside = 8  # x up to 0.457
                assert cell.until(lambda: cell.commands(), inside, 2 * S), executor_log.read_text()[-3000:]
                first = cell.commands()[0]
                assert first.header.frame_id == names.WORLD_FRAME and to_nanoseconds(first.header.stamp) == 2 * S
                assert first.pose.position.x < BOX_X_MAX
                probe.spin(2.0)
                assert len(cell.commands()) == 1, "asked again before the outcome"

                # its outcome: no new command until the next state, then one on it
                cell.report(first, 3 * S)
                probe.spin(2.0)
                assert len(cell.commands()) == 1, "asked again before the next state"
                assert cell.until(lambda: len(cell.commands()) >= 2, inside, 3 * S + S // 2)
                second = cell.commands()[1]
                assert to_nanoseconds(second.header.stamp) == 3 * S + S // 2

                # the sim was busy: asked again on the same state after a back-off
                cell.report(second, 3 * S + S // 2, executed=False, message=BUSY_MESSAGE)
                assert probe.wait_for(lambda: len(cell.commands()) >= 3, 30), executor_log.read_text()[-3000:]
                assert to_nanoseconds(cell.commands()[2].header.stamp) == 3 * S + S // 2
                assert policy.poll() is None and executor.poll() is None
        text = executor_log.read_text()
        assert "skipped grasp" in text and "Traceback" not in text
    finally:
        probe.close()
