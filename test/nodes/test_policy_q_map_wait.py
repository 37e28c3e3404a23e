"""policy_node's first decision held for its Q-map listeners (`q_map_listeners`), over real DDS against the fake cell
of test_policy_node: the decision waits until a /policy/q_maps subscriber matches, and that subscriber then gets the
first decision's Q maps; without one, the decision is made at `q_map_listeners_timeout`."""

from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import Image

from cell_contract import names
from cell_contract.sim_time import to_nanoseconds
from node_process import node_process
from ros_probe import RosProbe
from test_policy_node import POLICY_PARAMS, FakeCell, drive

WAITING = "the first decision waits for 1 subscriber(s) of the Q maps"
START_S = 180.0  # the policy's start-up on a loaded machine (torch, the network): a guard against a hang only


def logged(path, text: str):
    return lambda: path.exists() and text in path.read_text()


def test_the_first_decision_waits_for_a_q_map_subscriber_which_then_gets_every_decisions_q_maps(tmp_path):
    log_path = tmp_path / "policy.log"
    probe = RosProbe("fake_cell_q_maps")
    try:
        cell = FakeCell(probe)
        probe.subscribe(names.GRASP_COMMAND, PoseStamped)
        params = dict(POLICY_PARAMS, run_dir=str(tmp_path / "run"), max_attempts=3, q_map_listeners=1,
                      q_map_listeners_timeout=3600.0)
        with node_process("policy_node.node", params=params, log_path=log_path) as process:
            waiting = logged(log_path, WAITING)
            assert probe.wait_for(lambda: cell.commands > 0 or waiting(), START_S), log_path.read_text()[-3000:]
            assert cell.commands == 0, "a decision made before a Q-map subscriber matched"
            assert cell.resets >= 1, "the policy had a state to decide on"
            probe.spin(3.0)  # the watchdog would act on the held state within a second
            assert cell.commands == 0 and process.poll() is None, log_path.read_text()[-3000:]
            probe.subscribe(names.Q_MAPS, Image)
            drive(probe, cell, 3)
            commands = probe.messages[names.GRASP_COMMAND]
            assert probe.wait_for(lambda: len(probe.messages[names.Q_MAPS]) >= len(commands), 30)
        q_map_stamps = [to_nanoseconds(m.header.stamp) for m in probe.messages[names.Q_MAPS]]
        command_stamps = [to_nanoseconds(m.header.stamp) for m in commands]
        # each command is stamped with the state it was decided on, as is its decision's Q map
        assert q_map_stamps[0] == command_stamps[0], "the first decision's Q maps reached the subscriber"
        assert set(command_stamps) <= set(q_map_stamps)
        log = log_path.read_text()
        assert log.count(WAITING) == 1 and "1 Q-map listener(s) after" in log
    finally:
        probe.close()


def test_without_a_q_map_subscriber_the_first_decision_is_made_at_the_time_out(tmp_path):
    log_path = tmp_path / "policy.log"
    probe = RosProbe("fake_cell_no_viewer")
    try:
        cell = FakeCell(probe)
        params = dict(POLICY_PARAMS, run_dir=str(tmp_path / "run"), max_attempts=2, q_map_listeners=1,
                      q_map_listeners_timeout=2.0)
        with node_process("policy_node.node", params=params, log_path=log_path):
            assert probe.wait_for(logged(log_path, WAITING), START_S), log_path.read_text()[-3000:]
            drive(probe, cell, 2)
        log = log_path.read_text()
        assert log.count(WAITING) == 1
        assert "no 1 Q-map listener(s) after 2 s: deciding without them" in log
        assert log.index(WAITING) < log.index("deciding without them")
    finally:
        probe.close()
