"""The learner's parameters as the fleet runner sets them: decisions leave cores to the cells on one host."""

import os

import yaml

from grasp_cell.cell.fleet import FleetSpec, learner_processes


def learner_params(tmp_path, params_file=None, **spec) -> dict:
    fleet = FleetSpec(name="f", attempts=1, out=tmp_path, params_file=params_file, **spec)
    return learner_processes(fleet, 0, {}).node_params["policy_node"]


def test_one_host_fleets_give_each_decision_its_share_of_the_cores(tmp_path):
    cores = os.cpu_count() or 1
    assert learner_params(tmp_path, cells=2)["threads"] == max(1, cores // 2)
    assert learner_params(tmp_path, cells=4 * cores)["threads"] == 1
    assert "threads" not in learner_params(tmp_path, cells=1)  # one cell: the decision's own automatic choice
    assert "threads" not in learner_params(tmp_path, cells=2, role="learner")  # its cells run elsewhere


def test_a_thread_count_the_user_gave_is_kept(tmp_path):
    assert learner_params(tmp_path, cells=2, node_params={"policy_node": {"threads": 3}})["threads"] == 3
    params = tmp_path / "p.yaml"
    params.write_text(yaml.safe_dump({"/**/policy_node": {"ros__parameters": {"threads": 2}}}))
    assert "threads" not in learner_params(tmp_path, str(params), cells=2)  # the YAML's value stands
    params.write_text(yaml.safe_dump({"/**/grasp_sim_node": {"ros__parameters": {"camera_width": 160}}}))
    assert "threads" in learner_params(tmp_path, str(params), cells=2)
