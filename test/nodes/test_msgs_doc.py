"""Every node, started once with the shipped config/grasp_cell.yaml and introspected over DDS (as `ros2 node info`
and `ros2 param list` would), checked three ways:

- msgs_doc stays true to the code: every topic, service and parameter the running node creates is named on its
  page;
- config/grasp_cell.yaml configures it: the node takes the file's values;
- every parameter the study sets is one the node declares: ROS ignores an undeclared parameter given at start,
  so a misspelt learner setting or sim option would silently run another study than
  results/study-v2/protocol.yaml.

The checks only read from the node, so they share it: one start per node instead of one per check.
"""

import itertools
import re
from pathlib import Path

import pytest
import yaml
from rcl_interfaces.srv import GetParameters, ListParameters
from rclpy.parameter import parameter_value_to_python

from grasp_cell.study.driver import study_runs
from grasp_cell.study.protocol import load_protocol
from node_process import node_process
from ros_probe import RosProbe

REPO = Path(__file__).resolve().parents[2]
DOCS = REPO / "msgs_doc"
CONFIG = REPO / "config" / "grasp_cell.yaml"
PROTOCOL = REPO / "results" / "study-v2" / "protocol.yaml"
MODULES = {"grasp_sim_node": "grasp_sim_node.node", "heightmap_node": "heightmap_node.node",
           "policy_node": "policy_node.node", "scripted_policy": "scripted_policy_node.node",
           "cell_executor": "cell_executor.node"}
DOCUMENTED = ("grasp_sim_node", "heightmap_node", "policy_node", "cell_executor")  # pages in msgs_doc/, sections in the YAML
# Created by rclpy itself on every node, documented by ROS, not by us.
ROS_BUILTIN = ("/rosout", "/parameter_events", "use_sim_time", "start_type_description_service")


def _study_parameters() -> dict[str, set[str]]:
    """node -> every parameter name any step of any run of the protocol sets on it."""
    used: dict[str, set[str]] = {}
    for run in study_runs(load_protocol(PROTOCOL), Path("/nowhere")):
        for step in run.steps():
            for node, params in run.spec(step).node_params.items():
                used.setdefault(node, set()).update(params)
    return used


STUDIED = sorted(n for n, params in _study_parameters().items() if params)


class RunningNode:
    """A node process on the shipped YAML and a probe that reads its graph and parameters."""

    def __init__(self, name: str, probe: RosProbe, log: Path) -> None:
        self.name, self.probe, self.log = name, probe, log
        assert probe.wait_for(lambda: name in probe.node.get_node_names(), 60), f"{name} never appeared: " + \
            log.read_text()[-2000:]
        probe.spin(1.0)  # let discovery finish

    def call(self, service_type, service: str, request):
        client = self.probe.node.create_client(service_type, f"/{self.name}/{service}")
        assert client.wait_for_service(timeout_sec=60), self.log.read_text()[-2000:]
        future = client.call_async(request)
        assert self.probe.wait_for(future.done, 30)
        return future.result()

    def declared(self) -> set[str]:
        return set(self.call(ListParameters, "list_parameters", ListParameters.Request()).result.names)

    def values(self, names: list[str]) -> list:
        response = self.call(GetParameters, "get_parameters", GetParameters.Request(names=names))
        return [parameter_value_to_python(v) for v in response.values]

    def graph(self) -> tuple[set[str], set[str]]:
        """(topics it publishes or subscribes, services of its own: not the /<node>/... parameter services)."""
        node = self.probe.node
        pubs = node.get_publisher_names_and_types_by_node(self.name, "/")
        subs = node.get_subscriber_names_and_types_by_node(self.name, "/")
        services = node.get_service_names_and_types_by_node(self.name, "/")
        topics = {name for name, _ in pubs} | {name for name, _ in subs}
        return topics, {name for name, _ in services if not name.startswith(f"/{self.name}/")}


@pytest.fixture(scope="module")
def running(request, tmp_path_factory):
    """The node named by the test's parameter; pytest orders the tests so that each node starts once."""
    name = request.param
    tmp = tmp_path_factory.mktemp(name)
    args = ("--ros-args", "--params-file", str(CONFIG))
    if name == "policy_node":
        args += ("-p", f"run_dir:={tmp}")
    log = tmp / "node.log"
    with node_process(MODULES[name], *args, log_path=log) as process:
        probe = RosProbe(f"node_probe_{name}")
        try:
            yield RunningNode(name, probe, log)
        finally:
            probe.close()
        assert process.poll() is None, log.read_text()[-2000:]


@pytest.mark.parametrize("running", DOCUMENTED, indirect=True)
def test_every_topic_service_and_parameter_is_documented(running):
    page = DOCS / f"{running.name}.md"
    assert page.is_file(), f"msgs_doc/{running.name}.md is missing"
    text = page.read_text()
    topics, services = running.graph()
    names = (topics | services | running.declared()) - set(ROS_BUILTIN)
    assert topics, "introspection found no topics"
    undocumented = sorted(n for n in names if f"`{n}`" not in text and n not in _expanded_names(text))
    assert not undocumented, f"msgs_doc/{running.name}.md does not mention {undocumented}"


@pytest.mark.parametrize("running", DOCUMENTED, indirect=True)
def test_node_starts_with_the_shipped_yaml_and_takes_its_values(running):
    config = yaml.safe_load(CONFIG.read_text())
    expected = {**config["/**"]["ros__parameters"], **config["/**/" + running.name]["ros__parameters"]}
    assert dict(zip(expected, running.values(list(expected)))) == expected


@pytest.mark.parametrize("running", STUDIED, indirect=True)
def test_the_study_sets_only_declared_parameters(running):
    used = _study_parameters()[running.name]
    declared = running.declared()
    assert used <= declared, f"{running.name} does not declare {sorted(used - declared)}"


def _expanded_names(text: str) -> set[str]:
    """Names written in brace form on the pages, e.g. `workspace_{x,y,z}_{min,max}`."""
    names = set()
    for pattern in re.findall(r"`([^`]*\{[^`]*)`", text):
        parts = re.split(r"(\{[^}]*\})", pattern)
        options = [p[1:-1].split(",") if p.startswith("{") else [p] for p in parts]
        names.update("".join(combo) for combo in itertools.product(*options))
    return names
