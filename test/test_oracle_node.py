"""scripted_policy_node's oracle over real DDS: it reads the latched scene markers of a real
grasp_sim_node (its own subprocess) and clears a scene file's isolated blocks."""

from diagnostic_msgs.msg import DiagnosticArray

from cell_contract import names
from cell_contract.outcome import from_status
from node_process import node_process
from ros_probe import RosProbe


def test_the_oracle_clears_isolated_blocks_through_the_real_nodes(tmp_path):
    scene = tmp_path / "isolated.txt"
    scene.write_text("# two isolated blocks, each graspable across one side only\n"
                     "bar       0.95 0.50 0.10  0.45 -0.10 0.0255  0 0 0.7\n"
                     "flat_bar  0.10 0.75 0.75  0.60  0.12 0.013   0 0 2.2\n")
    sim_log, oracle_log = tmp_path / "sim.log", tmp_path / "oracle.log"
    # camera_rate 0: frames (and markers) only after primitives, so the oracle must not miss the one
    # that comes before its outcome
    probe = RosProbe("oracle_probe")  # listening before the nodes start: the first outcome comes fast
    try:
        probe.subscribe(names.OUTCOME, DiagnosticArray, False)
        with node_process("grasp_sim_node.node", params={"scene_file": str(scene), "camera_rate": 0.0},
                          log_path=sim_log) as sim, \
                node_process("scripted_policy_node.node", params={"mode": "oracle"}, log_path=oracle_log) as oracle:
            got = probe.wait_for(lambda: len(probe.messages[names.OUTCOME]) >= 2, 120)
            logs = f"sim: {sim_log.read_text()[-1500:]}\noracle: {oracle_log.read_text()[-1500:]}"
            assert got, logs
            assert sim.poll() is None and oracle.poll() is None, logs
        outcomes = [from_status(m.status[0]) for m in probe.messages[names.OUTCOME][:2]]
    finally:
        probe.close()
    assert [o.primitive for o in outcomes] == ["grasp", "grasp"] and all(o.executed for o in outcomes)
    assert all(o.success and not o.double_lift and o.objects_removed == 1 for o in outcomes), outcomes
    assert sorted(o.object_shape for o in outcomes) == ["bar", "flat_bar"]
    assert [o.reset_reason for o in outcomes] == ["", "cleared"] and outcomes[1].scene_objects == 2
