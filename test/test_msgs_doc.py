"""msgs_doc stays true to the code: every topic, service and parameter a running node
creates is named on its page (introspected over DDS, as `ros2 node info` would)."""

from pathlib import Path

import pytest
from rcl_interfaces.srv import ListParameters

from node_process import node_process
from ros_probe import RosProbe

DOCS = Path(__file__).resolve().parents[1] / "msgs_doc"
NODES = ("grasp_sim_node", "heightmap_node", "policy_node")
# Created by rclpy itself on every node, documented by ROS, not by us.
ROS_BUILTIN = ("/rosout", "/parameter_events", "use_sim_time", "start_type_description_service")


def introspect(probe: RosProbe, node_name: str):
    def graph():
        pubs = probe.node.get_publisher_names_and_types_by_node(node_name, "/")
        subs = probe.node.get_subscriber_names_and_types_by_node(node_name, "/")
        services = probe.node.get_service_names_and_types_by_node(node_name, "/")
        return pubs, subs, services

    assert probe.wait_for(lambda: node_name in probe.node.get_node_names(), 60), f"{node_name} never appeared"
    probe.spin(1.0)  # let discovery finish
    pubs, subs, services = graph()
    client = probe.node.create_client(ListParameters, f"/{node_name}/list_parameters")
    assert client.wait_for_service(timeout_sec=30)
    future = client.call_async(ListParameters.Request())
    assert probe.wait_for(future.done, 30)
    parameters = future.result().result.names
    topics = {name for name, _ in pubs} | {name for name, _ in subs}
    own_services = {name for name, _ in services if not name.startswith(f"/{node_name}/")}
    return topics, own_services, set(parameters)


@pytest.mark.parametrize("node_name", NODES)
def test_every_topic_service_and_parameter_is_documented(node_name, tmp_path):
    page = DOCS / f"{node_name}.md"
    assert page.is_file(), f"msgs_doc/{node_name}.md is missing"
    text = page.read_text()
    with node_process(f"{node_name}.node", params={"run_dir": str(tmp_path)} if node_name == "policy_node" else None,
                      log_path=tmp_path / "node.log"):
        probe = RosProbe(f"doc_probe_{node_name}")
        try:
            topics, services, parameters = introspect(probe, node_name)
        finally:
            probe.close()
    names = (topics | services | parameters) - set(ROS_BUILTIN)
    assert topics, "introspection found no topics"
    undocumented = sorted(n for n in names if f"`{n}`" not in text and n not in _expanded_names(text))
    assert not undocumented, f"msgs_doc/{node_name}.md does not mention {undocumented}"


def _expanded_names(text: str) -> set[str]:
    """Names written in brace form on the pages, e.g. `workspace_{x,y,z}_{min,max}`."""
    import itertools
    import re

    names = set()
    for pattern in re.findall(r"`([^`]*\{[^`]*)`", text):
        parts = re.split(r"(\{[^}]*\})", pattern)
        options = [p[1:-1].split(",") if p.startswith("{") else [p] for p in parts]
        names.update("".join(combo) for combo in itertools.product(*options))
    return names
