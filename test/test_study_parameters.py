"""Every parameter the study sets is one the nodes declare: ROS ignores an undeclared parameter given at start,
so a misspelt learner setting or sim option would silently run another study than results/study-v2/protocol.yaml."""

from pathlib import Path

import pytest
from rcl_interfaces.srv import ListParameters

from grasp_cell.study.driver import study_runs
from grasp_cell.study.protocol import load_protocol
from node_process import node_process
from ros_probe import RosProbe

PROTOCOL = Path(__file__).resolve().parents[1] / "results" / "study-v2" / "protocol.yaml"
MODULES = {"grasp_sim_node": "grasp_sim_node.node", "policy_node": "policy_node.node",
           "scripted_policy": "scripted_policy_node.node", "heightmap_node": "heightmap_node.node"}


def _study_parameters() -> dict[str, set[str]]:
    """node -> every parameter name any step of any run of the protocol sets on it."""
    used: dict[str, set[str]] = {}
    for run in study_runs(load_protocol(PROTOCOL), Path("/nowhere")):
        for step in run.steps():
            for node, params in run.spec(step).node_params.items():
                used.setdefault(node, set()).update(params)
    return used


def _declared(node_name: str, tmp_path: Path, params: dict) -> set[str]:
    with node_process(MODULES[node_name], params=params, log_path=tmp_path / f"{node_name}.log"):
        probe = RosProbe(f"study_parameters_{node_name}")
        try:
            assert probe.wait_for(lambda: node_name in probe.node.get_node_names(), 60), f"{node_name} never appeared"
            client = probe.node.create_client(ListParameters, f"/{node_name}/list_parameters")
            assert client.wait_for_service(timeout_sec=30)
            future = client.call_async(ListParameters.Request())
            assert probe.wait_for(future.done, 30)
            return set(future.result().result.names)
        finally:
            probe.close()


@pytest.mark.parametrize("node_name", sorted(n for n, params in _study_parameters().items() if params))
def test_the_study_sets_only_declared_parameters(node_name, tmp_path):
    used = _study_parameters()[node_name]
    declared = _declared(node_name, tmp_path, {"run_dir": str(tmp_path)} if node_name == "policy_node" else {})
    assert used <= declared, f"{node_name} does not declare {sorted(used - declared)}"
