"""A cell under a ROS namespace: the sim, heightmap and scripted policy nodes run under /cell_3 with
every topic, service and parameter inside it (only ROS's own /rosout and /parameter_events outside),
and grasps flow end to end there."""

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rosgraph_msgs.msg import Clock

from cell_contract import names
from node_process import node_process
from ros_probe import RosProbe

NAMESPACE = "/cell_3"
NODES = {"grasp_sim_node": "grasp_sim_node.node", "heightmap_node": "heightmap_node.node",
         "scripted_policy": "scripted_policy_node.node"}
SMALL_SIM = {"camera_width": 160, "camera_height": 120, "num_objects": 3, "camera_rate": 2.0, "seed": 5}
ROS_OWN = ("/rosout", "/parameter_events")


def test_a_namespaced_cell_keeps_everything_inside_its_namespace(tmp_path):
    with node_process(NODES["grasp_sim_node"], params=SMALL_SIM, namespace=NAMESPACE, log_path=tmp_path / "sim.log"), \
            node_process(NODES["heightmap_node"], params={"resolution": 0.004}, namespace=NAMESPACE,
                         log_path=tmp_path / "heightmap.log"), \
            node_process(NODES["scripted_policy"], namespace=NAMESPACE, log_path=tmp_path / "policy.log"):
        probe = RosProbe("namespace_probe")
        try:
            outcome_topic = names.absolute(names.OUTCOME, NAMESPACE)
            clock_topic = names.absolute(names.CLOCK, NAMESPACE)
            probe.subscribe(outcome_topic, DiagnosticArray)
            probe.subscribe(clock_topic, Clock)
            probe.subscribe("/clock", Clock)
            assert probe.wait_for(lambda: probe.messages[outcome_topic], 240), \
                "no grasp outcome on " + outcome_topic + "\n" + (tmp_path / "policy.log").read_text()[-2000:]
            assert probe.wait_for(lambda: probe.messages[clock_topic], 30), "no clock on " + clock_topic
            probe.spin(1.0)
            assert not probe.messages["/clock"], "a namespaced sim published the global /clock"

            graph = probe.node
            for node in NODES:
                assert probe.wait_for(lambda node=node: (node, NAMESPACE) in graph.get_node_names_and_namespaces(), 30), node
                topics = {name for name, _ in graph.get_publisher_names_and_types_by_node(node, NAMESPACE)}
                topics |= {name for name, _ in graph.get_subscriber_names_and_types_by_node(node, NAMESPACE)}
                services = {name for name, _ in graph.get_service_names_and_types_by_node(node, NAMESPACE)}
                outside = sorted(n for n in topics | services if not n.startswith(NAMESPACE + "/") and n not in ROS_OWN)
                assert topics and not outside, f"{node} names outside {NAMESPACE}: {outside}"
            assert (names.absolute(names.RESET_SCENE_SERVICE, NAMESPACE)
                    in {name for name, _ in graph.get_service_names_and_types()})

            # parameters live on the namespaced node, settable as `ros2 param set /cell_3/grasp_sim_node ...`
            client = graph.create_client(SetParameters, f"{NAMESPACE}/grasp_sim_node/set_parameters")
            assert client.wait_for_service(timeout_sec=30)
            request = SetParameters.Request(parameters=[Parameter(
                name="max_failures", value=ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=4))])
            future = client.call_async(request)
            assert probe.wait_for(future.done, 30)
            assert future.result().results[0].successful
        finally:
            probe.close()
