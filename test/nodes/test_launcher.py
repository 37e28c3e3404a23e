"""The launcher, with real processes: what a node is given by name (a `grasp_cell run` flag) wins over the --params
YAML, even over a section of the YAML written for that very node; the viewer beside a cell speaks for the command
it runs under."""

import os
import re
import time

import yaml

from cell_contract.dds import cell_environment
from grasp_cell.cell.launcher import CellProcesses, start_viewer


def started_resolution(tmp_path, document: dict, flags: dict) -> float:
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(document))
    cell = CellProcesses(int(os.environ["ROS_DOMAIN_ID"]), tmp_path / "logs", {"heightmap_node": flags}, str(params))
    log = tmp_path / "logs" / "heightmap_node.log"
    try:
        cell.start()
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not re.search(r"heightmaps \d+x\d+ at", cell.log_tail("heightmap_node")):
            assert not cell.dead(), cell.log_tail("heightmap_node")
            time.sleep(0.2)
    finally:
        cell.stop()
    found = re.search(r"heightmaps \d+x\d+ at ([0-9.]+) m", log.read_text())
    assert found, log.read_text()[-1500:]
    return float(found.group(1))


def test_a_flag_wins_over_the_yaml_section_of_its_node(tmp_path):
    # a section for every node first, then one for heightmap_node, then every node again: each later section
    # overrides the one before, and the flag overrides them all
    document = {"/**/heightmap_node": {"ros__parameters": {"resolution": 0.004}},
                "/**": {"ros__parameters": {"resolution": 0.005}},
                "/**/*": {"ros__parameters": {"workspace_z_min": -0.002}}}
    # "3e-3" as `-p resolution:=3e-3` would give it: rcl reads a double from the text
    assert started_resolution(tmp_path, document, {"resolution": "3e-3"}) == 0.003
    written = yaml.safe_load((tmp_path / "logs" / "heightmap_node.flags.yaml").read_text())
    assert list(written) == ["/**/**/*"]  # a pattern the user's file lacks


def test_the_viewer_names_the_command_it_runs_under(tmp_path, capsys):
    viewer = start_viewer(cell_environment(int(os.environ["ROS_DOMAIN_ID"])), tmp_path / "logs",
                          tmp_path / "view.rrd", command="grasp_cell evaluate")
    try:
        printed = capsys.readouterr().err
    finally:
        if viewer is not None:
            viewer.stop()
    # served (an address) or not (the view extra missing): either way under the command's name only
    assert printed.startswith("grasp_cell evaluate: ") and "grasp_cell run" not in printed, printed
