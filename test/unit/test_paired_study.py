"""grasp_sim_node.paired_study: a forked child starts from the driving cell's world bit for bit, a child's setting
reaches the arm, the paired interval has its known answer and the tables round-trip. Real PyBullet, no ROS."""

import math

import numpy as np
import pytest

from grasp_sim_node.cell import CellConfig, GraspCell
from grasp_sim_node.outcome_study import scripted_command, scripted_policy
from grasp_sim_node.paired_study import (NULL, executed, in_child, paired_difference, paired_run, read_pairs,
                                         summarize, write_pairs)


def _scripted_commands(seed: int, count: int) -> list:
    """The outcome study's first `count` commands on `seed`'s scene (chosen on a scene of their own)."""
    cell = GraspCell(CellConfig(seed=seed))
    policy = scripted_policy(seed)
    commands = []
    try:
        for k in range(count):
            command = scripted_command(cell, policy, k)
            executed(cell, command)
            commands.append(command)
    finally:
        cell.close()
    return commands


@pytest.fixture(scope="module")
def rows():
    settings = {NULL: {}, "few_move_iterations": {"move_ik_iterations": 3}}
    return paired_run(101, _scripted_commands(101, 6), settings, log=lambda line: None)


def test_a_child_without_changes_ends_where_the_driving_cell_does(rows):
    assert len(rows) == 6 and all(row["null_exact"] for row in rows)
    assert {row["primitive"] for row in rows} == {"grasp", "push"}


def test_a_childs_setting_reaches_its_physics(rows):
    """Three IK iterations per move leave the arm off its path: the scenes it leaves differ from null's."""
    assert any(row["few_move_iterations"]["shift_vs_null_m"] > 0 for row in rows)


def test_a_reconfigured_cell_hands_its_ik_settings_to_the_arm():
    cell = GraspCell(CellConfig(seed=3, num_objects=1))
    try:
        cell.reconfigure(ik_iterations=40, move_ik_iterations=7, ik_stride=2)
        assert (cell.arm.ik_iterations, cell.arm.move_ik_iterations, cell.arm.ik_stride) == (40, 7, 2)
        command = ("grasp", *cell.object_pose(cell.objects[0])[0], 0.0)
        assert in_child(cell, {"move_ik_iterations": 50}, command)["executed"]
        assert cell.arm.move_ik_iterations == 7  # the child's change stays in the child
    finally:
        cell.close()


def test_the_paired_interval_has_its_known_answer():
    # b = 3 pairs where only the candidate succeeded, c = 1 where only null did, 6 alike, n = 10
    pairs = [(True, False)] * 3 + [(False, True)] + [(True, True)] * 2 + [(False, False)] * 4
    result = paired_difference(pairs)
    half = 1.96 * math.sqrt(4 / 100 - 4 / 1000)
    assert (result["n"], result["b"], result["c"], result["difference"]) == (10, 3, 1, 0.2)
    assert result["interval"] == [round(0.2 - half, 4), round(0.2 + half, 4)]
    assert paired_difference([(True, True), (False, False)])["interval"] == [0.0, 0.0]


def test_the_tables_round_trip_and_summarize(rows, tmp_path):
    names = (NULL, "few_move_iterations")
    write_pairs(tmp_path / "pairs.csv", rows, names)
    back = read_pairs(tmp_path / "pairs.csv", names)
    for row, again in zip(rows, back):
        assert row["null_exact"] == again["null_exact"] and row["primitive"] == again["primitive"]
        for name in names:
            assert [float(row[name][f]) for f in ("executed", "success", "removed", "reset", "cpu_s")] == \
                [float(again[name][f]) for f in ("executed", "success", "removed", "reset", "cpu_s")]
            assert np.isclose(row[name]["shift_vs_null_m"], again[name]["shift_vs_null_m"]) or \
                row[name]["shift_vs_null_m"] == again[name]["shift_vs_null_m"]
    summary = summarize({"seed101": back}, ["few_move_iterations"], margin=0.02)
    assert summary["null_exact"] and summary["commands"] == 6
    assert summary["few_move_iterations"]["grasp_success"]["n"] + summary["few_move_iterations"]["pushes_moved"]["n"] == 6


def test_a_study_folder_is_analysed_from_its_study_json(rows, tmp_path):
    import json
    from grasp_sim_node.paired_study import analyse
    settings = {NULL: {}, "few_move_iterations": {"move_ik_iterations": 3}}
    (tmp_path / "study.json").write_text(json.dumps({"seeds": [101], "settings": settings, "margin": 0.02}))
    write_pairs(tmp_path / "pairs-seed101.csv", rows, settings)
    summary = analyse(tmp_path)
    assert json.loads((tmp_path / "summary.json").read_text()) == json.loads(json.dumps(summary))
    assert summary["runs"] == ["seed101"] and summary["null_exact"]
