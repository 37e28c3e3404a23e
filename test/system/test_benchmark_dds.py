"""The benchmark's sim side over real DDS, each node its own subprocess: scripted_policy_node's oracle
reads the latched scene markers of a real grasp_sim_node and clears a scene file's isolated blocks; the
scene_file parameter and the reset_scene service, with bad files refused and the node kept running."""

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

    def one_scene():
        """The first two outcomes of one scene, in order (discovery may cost the probe the very first)."""
        got = [from_status(m.status[0]) for m in probe.messages[names.OUTCOME]]
        for first, second in zip(got, got[1:]):
            if first.reset_reason == "" and second.reset_reason == "cleared":
                return [first, second]
        return None

    try:
        probe.subscribe(names.OUTCOME, DiagnosticArray, False)
        with node_process("grasp_sim_node.node", params={"scene_file": str(scene), "camera_rate": 0.0},
                          log_path=sim_log) as sim, \
                node_process("scripted_policy_node.node", params={"mode": "oracle"}, log_path=oracle_log) as oracle:
            got = probe.wait_for(lambda: one_scene() is not None or len(probe.messages[names.OUTCOME]) >= 6, 120)
            logs = f"sim: {sim_log.read_text()[-1500:]}\noracle: {oracle_log.read_text()[-1500:]}"
            assert got, logs
            assert sim.poll() is None and oracle.poll() is None, logs
        outcomes = one_scene()
        everything = [from_status(m.status[0]) for m in probe.messages[names.OUTCOME]]
    finally:
        probe.close()
    # every command the oracle sent was executed (none came while the sim was busy) and took a block
    assert outcomes is not None and all(o.executed for o in everything), everything
    assert all(o.primitive == "grasp" and o.success and not o.double_lift and o.objects_removed == 1
               for o in everything), everything
    assert sorted(o.object_shape for o in outcomes) == ["bar", "flat_bar"] and outcomes[1].scene_objects == 2

def test_scene_file_set_at_runtime_a_bad_one_refused_and_reset_scene_reloads_it(tmp_path):
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    from std_srvs.srv import Trigger
    from visualization_msgs.msg import Marker, MarkerArray

    good, bad = tmp_path / "good.txt", tmp_path / "bad.txt"
    good.write_text("cube 1 0 0  0.45 0.0 0.0255  0 0 0\nplate 0 0 1  0.60 0.1 0.008  0 0 0\n")
    bad.write_text("cube 1 0 0  0.45 0.0 0.0255  0 0 0\ncube 1 0 0  0.95 0.0 0.0255  0 0 0\n")
    log = tmp_path / "sim.log"
    with node_process("grasp_sim_node.node", params={"camera_rate": 0.0}, log_path=log) as sim:
        probe = RosProbe("scene_file_probe")
        try:
            probe.subscribe(names.SCENE, MarkerArray, True)
            setter = probe.node.create_client(SetParameters, "/grasp_sim_node/set_parameters")
            reset = probe.node.create_client(Trigger, names.RESET_SCENE_SERVICE)
            assert setter.wait_for_service(timeout_sec=60) and reset.wait_for_service(timeout_sec=10), log.read_text()

            def call(client, request):
                future = client.call_async(request)
                assert probe.wait_for(future.done, 60), log.read_text()[-2000:]
                return future.result()

            def set_scene(path):
                request = SetParameters.Request(parameters=[Parameter("scene_file", value=str(path)).to_parameter_msg()])
                return call(setter, request).results[0]

            refused = set_scene(bad)
            assert not refused.successful and f"{bad}:2:" in refused.reason and "outside the workspace" in refused.reason
            assert set_scene(good).successful
            assert call(reset, Trigger.Request()).success
            assert probe.wait_for(lambda: [m.ns for m in probe.messages[names.SCENE][-1].markers
                                           if m.action == Marker.ADD] == ["cube", "plate"], 30)
            good.write_text("cube 1 0 0  0.45 0.0 0.0255  0 0 0\n cube 1 0 0  0.45 0 0\n")  # broken on disk
            kept = call(reset, Trigger.Request())
            assert not kept.success and f"{good}:2:" in kept.message
        finally:
            probe.close()
        assert sim.poll() is None, log.read_text()[-2000:]  # bad input never kills the node
    assert "refused" in log.read_text() and "not reloaded" in log.read_text()


def test_a_busy_answer_is_no_failure_of_the_oracles_object():
    """The sim answers "busy" to a command that came while a primitive ran: the oracle asks for the same grasp
    again rather than counting the top object as one it failed on (an executed failed grasp does move it on)."""
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import PoseStamped
    from visualization_msgs.msg import Marker, MarkerArray

    from cell_contract.outcome import BUSY_MESSAGE, Outcome, to_status

    stamp = Time(sec=10)
    scene = MarkerArray()
    for marker_id, (x, y, z, height) in enumerate([(0.45, -0.05, 0.01, 0.02), (0.60, 0.10, 0.025, 0.05)]):
        marker = Marker(id=marker_id, action=Marker.ADD, type=Marker.CUBE)
        marker.header.stamp, marker.header.frame_id = stamp, names.WORLD_FRAME
        marker.pose.position.x, marker.pose.position.y, marker.pose.position.z = x, y, z
        marker.pose.orientation.w = 1.0
        marker.scale.x, marker.scale.y, marker.scale.z = 0.1, 0.05, height
        scene.markers.append(marker)

    def outcome(**values) -> DiagnosticArray:
        msg = DiagnosticArray(status=[to_status(Outcome("grasp", **values))])
        msg.header.stamp = stamp
        return msg

    probe = RosProbe("sim_stand_in")
    try:
        probe.subscribe(names.GRASP_COMMAND, PoseStamped)
        scene_pub = probe.publisher(names.SCENE, MarkerArray, latched=True)
        outcome_pub = probe.publisher(names.OUTCOME, DiagnosticArray)
        with node_process("scripted_policy_node.node", params={"mode": "oracle"}) as oracle:
            scene_pub.publish(scene)
            commands = probe.wait_for_messages(names.GRASP_COMMAND, 1, 60)
            assert commands and oracle.poll() is None
            assert probe.wait_for_subscribers(outcome_pub)
            outcome_pub.publish(outcome(executed=False, message=BUSY_MESSAGE))
            probe.wait_for_messages(names.GRASP_COMMAND, 2, 30)
            outcome_pub.publish(outcome(executed=True, attempt=1, objects_remaining=2))  # a failed grasp
            probe.wait_for_messages(names.GRASP_COMMAND, 3, 30)
            assert oracle.poll() is None
    finally:
        probe.close()
    points = [(round(c.pose.position.x, 3), round(c.pose.position.y, 3)) for c in probe.messages[names.GRASP_COMMAND]]
    assert points[:3] == [(0.6, 0.1), (0.6, 0.1), (0.45, -0.05)], points
