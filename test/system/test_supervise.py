"""The one supervision loop (grasp_cell/cell/supervise.py) on real cells: a node that dies ends the run with its
log, a cell that makes no progress ends it after the stall time-out, and either way every node it started has
been stopped and waited for (an exit code each) and the run directory holds the summary. Also the resume check
every run directory makes."""

import time

import pytest

from grasp_cell.cell import supervise
from grasp_cell.cell.run import RunSpec, run_cell
from grasp_cell.cell.run_directory import RunDirectory

NODES = ("grasp_sim_node", "heightmap_node", "scripted_policy")


def test_a_node_that_dies_ends_the_run_with_its_log_and_every_other_node_stops(tmp_path):
    spec = RunSpec(name="dead", attempts=3, out=tmp_path, node_params={
        "grasp_sim_node": {"object_set": "bogus"}, "heightmap_node": {}, "scripted_policy": {"mode": "random"}})
    summary = run_cell(spec, show_progress=False)
    assert summary["error"].startswith("grasp_sim_node exited:\n"), summary["error"]
    assert "object_set must be one of" in summary["error"]  # the node's own log says why
    assert set(summary["exit_codes"]) == set(NODES) and all(isinstance(c, int) for c in summary["exit_codes"].values())
    assert summary["exit_codes"]["grasp_sim_node"] != 0
    assert RunDirectory(spec.run_dir).read_summary()["error"] == summary["error"]


def test_a_cell_without_progress_ends_after_the_stall_time_out(tmp_path, monkeypatch):
    monkeypatch.setattr(supervise, "STALL_TIMEOUT_S", 4.0)
    # a sim and its heightmaps with nobody to command them: the cell runs, nothing is ever executed
    spec = RunSpec(name="stalled", attempts=3, out=tmp_path, node_params={
        "grasp_sim_node": {"camera_rate": 0.5}, "heightmap_node": {}})
    start = time.monotonic()
    summary = run_cell(spec, show_progress=False)
    assert summary["error"].startswith("no executed action for 4 s (0 commands rejected in all)"), summary["error"]
    assert summary["wall_s"] >= 4.0 and time.monotonic() - start < 120  # it stopped at the stall, not at a hang
    assert set(summary["exit_codes"]) == {"grasp_sim_node", "heightmap_node"}
    assert all(isinstance(c, int) for c in summary["exit_codes"].values())
    assert summary["attempts"] == 0 and RunDirectory(spec.run_dir).summary_json.is_file()


def test_a_run_directory_with_a_run_in_it_is_only_taken_over_with_resume(tmp_path):
    directory = RunDirectory(tmp_path / "run")
    directory.claim(resume=False)  # new: created
    directory.claim(resume=False)  # empty: nothing to lose
    directory.write_summary({"name": "run"})
    with pytest.raises(SystemExit, match="exists; pass --resume"):
        directory.claim(resume=False)
    directory.claim(resume=True)
    assert directory.read_summary() == {"name": "run"}
