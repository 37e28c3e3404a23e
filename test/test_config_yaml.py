"""config/grasp_cell.yaml configures every node: each starts with it and reports its values."""

from pathlib import Path

import pytest
import yaml
from rcl_interfaces.srv import GetParameters
from rclpy.parameter import parameter_value_to_python

from node_process import node_process
from ros_probe import RosProbe

CONFIG = Path(__file__).resolve().parents[1] / "config" / "grasp_cell.yaml"


@pytest.mark.parametrize("node_name", ["grasp_sim_node", "heightmap_node", "policy_node"])
def test_node_starts_with_the_shipped_yaml_and_takes_its_values(node_name, tmp_path):
    config = yaml.safe_load(CONFIG.read_text())
    expected = {**config["/**"]["ros__parameters"], **config["/**/" + node_name]["ros__parameters"]}
    args = ("--ros-args", "--params-file", str(CONFIG))
    if node_name == "policy_node":
        args += ("-p", f"run_dir:={tmp_path}")
    log = tmp_path / "node.log"
    with node_process(f"{node_name}.node", *args, log_path=log) as process:
        probe = RosProbe(f"yaml_probe_{node_name}")
        try:
            client = probe.node.create_client(GetParameters, f"/{node_name}/get_parameters")
            assert client.wait_for_service(timeout_sec=60), log.read_text()[-2000:]
            future = client.call_async(GetParameters.Request(names=list(expected)))
            assert probe.wait_for(future.done, 30)
            values = [parameter_value_to_python(v) for v in future.result().values]
        finally:
            probe.close()
        assert process.poll() is None, log.read_text()[-2000:]
    assert dict(zip(expected, values)) == expected
