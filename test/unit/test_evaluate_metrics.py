"""`grasp_cell evaluate`'s metrics, after VPG (Zeng et al. 2018), on a synthetic stream of outcomes: runs cut at
scene resets, completion, grasp success, action efficiency, and their bootstrap intervals over runs and scenes."""

import json

import numpy as np
import pytest

from grasp_cell.evaluate.benchmark_metrics import (
    METRICS, RunResult, bootstrap_ci, evaluation, per_run_values, runs_of, segment_runs, table,
)


def outcome(primitive, success=False, removed=0, reset="", executed=True, lifted=""):
    """An outcomes.csv row as the file reads back (strings)."""
    return {"primitive": primitive, "executed": "1" if executed else "0", "success": str(success).lower(),
            "objects_removed": str(removed), "scene_reset": str(bool(reset)).lower(), "reset_reason": reset,
            "objects_remaining": "7", "lifted_shapes": lifted}


def synthetic_log():
    """Three complete test runs and a cut-off fourth:
    1. cleared: push, grasp ok, failed grasp, rejected command, double lift (2 objects, 1 success), grasp ok;
    2. ended by failures: one grasp ok, then failed grasps;
    3. cleared by pushing the last object out of the workspace after one grasp;
    4. (cut off) one grasp, no reset."""
    run1 = [outcome("push", True), outcome("grasp", True, 1), outcome("grasp"), outcome("grasp", executed=False),
            outcome("grasp", True, 2, lifted="cube,bar"), outcome("grasp", True, 1, reset="cleared")]
    run2 = [outcome("grasp", True, 1)] + [outcome("grasp") for _ in range(9)] + [outcome("grasp", reset="failures")]
    run3 = [outcome("grasp", True, 1), outcome("push", True, 1, reset="cleared")]
    run4 = [outcome("grasp", True, 1)]
    return run1 + run2 + run3 + run4


def test_segment_runs_counts_actions_objects_and_completion():
    runs = segment_runs(synthetic_log())
    assert runs == [RunResult(True, 4, 3, 1, 4), RunResult(False, 11, 1, 0, 1), RunResult(True, 1, 1, 1, 2)]
    assert [r.actions for r in runs] == [5, 11, 2]


def test_metrics_follow_vpg_definitions():
    runs = segment_runs(synthetic_log())
    doc = evaluation(runs, "scenes/x.txt", "learned", "models/default", 4)
    assert list(doc) == ["scene", "policy", "model", "runs", "objects", *METRICS, "per_run"]
    assert doc["runs"] == 3 and doc["objects"] == 4
    assert doc["completion"]["mean"] == pytest.approx(2 / 3, abs=1e-4)
    # grasp success: mean over runs of successes / grasps (a double lift is one success)
    assert doc["grasp_success"]["mean"] == pytest.approx(np.mean([3 / 4, 1 / 11, 1 / 1]), abs=1e-4)
    # action efficiency: over completed runs only, objects removed / actions (pushes count)
    assert doc["action_efficiency"]["mean"] == pytest.approx(np.mean([4 / 5, 2 / 2]), abs=1e-4)
    assert doc["grasp_to_push_ratio"]["mean"] == pytest.approx(np.mean([4 / 5, 11 / 11, 1 / 2]), abs=1e-4)
    for name in METRICS:
        low, high = doc[name]["ci95"]
        assert 0.0 <= low <= doc[name]["mean"] <= high <= 1.0, name
    assert doc["per_run"][0] == {"completed": True, "grasps": 4, "grasp_successes": 3, "pushes": 1, "objects_removed": 4}
    assert runs_of(json.loads(json.dumps(doc))) == runs
    assert "| x | 3 | 66.7 [" in table([("x", doc)])
    # more objects removed than actions (a double lift clearing the scene) is an efficiency of 1, not above
    lucky = evaluation([RunResult(True, 1, 1, 0, 2)], "s", "oracle", None, 2)
    assert lucky["action_efficiency"] == {"mean": 1.0, "ci95": [1.0, 1.0]}


def test_tabulate_reads_evaluation_files(tmp_path):
    from grasp_cell.evaluate.evaluate import tabulate

    doc = evaluation(segment_runs(synthetic_log()), "clutter:10:blocks", "oracle", None, 10)
    (tmp_path / "oracle-clutter10").mkdir()
    (tmp_path / "oracle-clutter10" / "evaluation.json").write_text(json.dumps(doc))
    assert "| oracle-clutter10 | 3 | 66.7 [" in tabulate([str(tmp_path / "oracle-clutter10" / "evaluation.json")])
    with pytest.raises(SystemExit, match="cannot read"):
        tabulate([str(tmp_path / "missing.json")])


def test_older_outcomes_without_reset_reason():
    """Outcomes of a sim that gave no reset_reason or objects_removed: a run is cleared when its lifts add up to the
    scene's objects."""
    rows = [dict(outcome("grasp", True, lifted="cube"), objects_removed="", reset_reason=""),
            dict(outcome("grasp", True, lifted="cube,cylinder", reset="x"), objects_removed="", reset_reason=""),
            dict(outcome("grasp", False, reset="x"), objects_removed="", reset_reason="")]
    assert segment_runs(rows, objects=3) == [RunResult(True, 2, 2, 0, 3), RunResult(False, 1, 0, 0, 0)]


def test_bootstrap_interval():
    assert bootstrap_ci(np.array([]),) is None
    assert bootstrap_ci(np.ones(30)) == (1.0, 1.0)
    values = np.r_[np.ones(15), np.zeros(15)]
    low, high = bootstrap_ci(values)
    assert 0.3 < low < 0.5 < high < 0.7  # ~0.5 +- 1.96 * 0.091
    assert bootstrap_ci(values) == (low, high)  # seeded: the same runs give the same interval
    none_completed = per_run_values([RunResult(False, 3, 0, 0, 0)])
    assert none_completed["action_efficiency"][0].size == 0
    assert evaluation([RunResult(False, 3, 0, 0, 0)], "s", "random", None, 3)["action_efficiency"] == {"mean": None, "ci95": None}


def test_bootstrap_over_scenes_resamples_whole_scenes():
    """Three runs each of 10 scenes, the runs of a scene identical (a deterministic policy on a fixed scene): the
    interval over scenes is that of 10 values, not of 30."""
    per_scene = np.r_[np.ones(5), np.zeros(5)]
    values, groups = np.repeat(per_scene, 3), np.repeat(np.arange(10), 3)
    by_scene = bootstrap_ci(values, groups)
    assert by_scene == pytest.approx(bootstrap_ci(per_scene), abs=0.05)
    by_run = bootstrap_ci(values)
    assert by_scene[1] - by_scene[0] > 1.4 * (by_run[1] - by_run[0])
    runs = [RunResult(bool(v), 1, int(v), 0, int(v)) for v in values]
    doc = evaluation(runs, ["s"] * 10, "learned", None, [1] * 10, groups=groups)
    assert doc["completion"]["ci95"] == pytest.approx(list(by_scene), abs=1e-4)
