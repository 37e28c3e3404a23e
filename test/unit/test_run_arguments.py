"""`grasp_cell run`'s camera layout and remap rules, from the command line to the nodes' --ros-args: a bad rule
is refused before anything starts."""

import pytest
import yaml

from cell_contract import names
from grasp_cell.cell.node_arguments import cell_remaps, parse_remap, ros_args, write_flags_file
from grasp_cell.cell.run import fleet_spec_from_args, spec_from_args
from grasp_cell.cli import build_parser

NODES = ("grasp_sim_node", "heightmap_node", "policy_node")


def run_args(*flags: str):
    return build_parser(only="run").parse_args(["run", "--attempts", "3", "--name", "n", *flags])


def test_the_default_is_the_cell_layout_with_no_remaps():
    spec = spec_from_args(run_args())
    assert spec.camera_layout == "cell" and spec.remaps == ()
    assert "camera_layout" not in spec.node_params["grasp_sim_node"]  # the sim's own default
    assert cell_remaps(spec.camera_layout, spec.remaps, NODES) == {}


def test_realsense_points_heightmap_node_at_realsense_ros_topics_and_user_rules_follow():
    spec = spec_from_args(run_args("--camera-layout", "realsense", "--remap", "policy_node:policy/metrics:=metrics",
                                   "--remap", "heightmap_node:heightmap/color:=hm/color"))
    assert spec.camera_layout == "realsense"
    remaps = cell_remaps(spec.camera_layout, spec.remaps, NODES)
    assert remaps["heightmap_node"] == [f"{names.COLOR_IMAGE}:={names.REALSENSE_COLOR_IMAGE}",
                                        f"{names.DEPTH_IMAGE}:={names.REALSENSE_DEPTH_IMAGE}",
                                        f"{names.COLOR_CAMERA_INFO}:={names.REALSENSE_COLOR_CAMERA_INFO}",
                                        "heightmap/color:=hm/color"]
    assert remaps["policy_node"] == ["policy/metrics:=metrics"]
    assert set(remaps) == {"heightmap_node", "policy_node"}
    args = ros_args({"seed": 1}, None, "/cell_2", remaps["policy_node"])
    assert args[args.index("policy/metrics:=metrics") - 1] == "-r" and "__ns:=/cell_2" in args
    fleet = fleet_spec_from_args(run_args("--cells", "2", "--camera-layout", "realsense"))
    assert fleet.camera_layout == "realsense" and "heightmap_node" in fleet.node_remaps()


@pytest.mark.parametrize("rule, says", [
    ("heightmap_node", "NODE:FROM:=TO"), ("heightmap_node:a=b", "NODE:FROM:=TO"),
    ("heightmap_node::=b", "NODE:FROM:=TO"), ("heightmap_node:a:=", "NODE:FROM:=TO"),
    (":a:=b", "NODE:FROM:=TO"), ("heightmap_node:a:=b:=c", "NODE:FROM:=TO"),
    ("camera_node:a:=b", "no node 'camera_node'"),
    ("cell_executor:a:=b", "no node 'cell_executor'"),  # only with --executor external
])
def test_a_bad_rule_is_a_clear_error_before_anything_starts(rule, says, tmp_path):
    with pytest.raises(ValueError, match=says):
        parse_remap(rule, NODES)
    with pytest.raises(SystemExit, match=says):
        spec_from_args(run_args("--out", str(tmp_path), "--remap", rule))
    assert not (tmp_path / "n").exists()  # no run directory claimed


def test_the_executor_takes_a_rule_when_it_is_part_of_the_cell():
    spec = spec_from_args(run_args("--executor", "external", "--remap", "cell_executor:a:=b"))
    assert cell_remaps("cell", spec.remaps, tuple(spec.node_params)) == {"cell_executor": ["a:=b"]}


def test_a_layout_the_sim_does_not_know_is_refused():
    with pytest.raises(SystemExit):
        run_args("--camera-layout", "kinect")
    with pytest.raises(ValueError, match="kinect"):
        cell_remaps("kinect")


def test_the_flags_file_holds_each_value_as_its_p_rule_would(tmp_path):
    user = tmp_path / "user.yaml"
    user.write_text(yaml.safe_dump({"/**/*": {"ros__parameters": {"seed": 1}}}))
    flags = {"seed": 3, "eval": "true", "camera_rate": 0.5, "lr": "1e-4", "run_dir": "/tmp/x",
             "camera_eye": [0.1, 0.2, 0.3], "scene_file": ""}
    path = write_flags_file(tmp_path / "flags.yaml", flags, str(user))
    # the text after `key:=` verbatim, so rcl types it as it types a -p rule (1e-4 a double), under a pattern the
    # user's file does not use
    assert path.read_text().splitlines() == [
        "/**/**/*:", "  ros__parameters:", "    seed: 3", "    eval: true", "    camera_rate: 0.5", "    lr: 1e-4",
        "    run_dir: /tmp/x", "    camera_eye: [0.1, 0.2, 0.3]", '    scene_file: ""']
    args = ros_args(flags, str(user), "", (), path)
    assert args[-4:] == ["--params-file", str(user), "--params-file", str(path)] and "-p" not in args
    with pytest.raises(ValueError, match="one line"):
        write_flags_file(tmp_path / "bad.yaml", {"scene_file": "a\nb"}, str(user))
