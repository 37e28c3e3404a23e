"""`grasp_cell evaluate`: VPG's metrics on a synthetic stream of outcomes (pure), the network-only model's export
and load, and the command end to end through the real nodes over DDS."""

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from grasp_cell.evaluate.metrics import (
    METRICS, RunResult, bootstrap_ci, evaluation, per_run_values, runs_of, segment_runs, table,
)
from grasp_cell.evaluate.evaluate import model_sha256
from policy_node.agent import CHECKPOINT_FILE, MODEL_FILE, MODEL_FORMAT, CheckpointError, DQNAgent

from test_policy_agent import parameters, run_steps, scene, small_config

REPO = Path(__file__).resolve().parents[1]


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


def test_model_export_load_round_trip(tmp_path):
    trained = DQNAgent(small_config())
    run_steps(trained, [1, 2, 3, 4, 5, 6])
    checkpoint = trained.save(tmp_path / "checkpoint")
    path = trained.export_model(tmp_path / "model", {"training_attempts": 5})
    assert path == tmp_path / "model" / MODEL_FILE
    assert sorted(p.name for p in path.parent.iterdir()) == [MODEL_FILE]  # no replay memory beside it
    assert path.stat().st_size <= 5 * 1024 * 1024 < checkpoint.stat().st_size + 5 * 1024 * 1024
    payload = torch.load(path, weights_only=True)
    assert payload["format"] == MODEL_FORMAT and "optimizer" not in payload and "replay" not in payload
    for source in (path.parent, path):  # the directory or the file
        back, extra = DQNAgent.load(source, small_config(), eval_mode=True)
        assert extra == {} and len(back.memory) == 0 and back.steps == trained.steps
        for a, b in zip(parameters(trained), parameters(back)):
            assert torch.equal(a, b)
        state = scene(11)
        trained.eval_mode = True
        assert torch.equal(back.q_maps(state), trained.q_maps(state))
        decision, again = back.decide(state), trained.decide(state)
        assert (decision.primitive, decision.rotation, decision.row, decision.col) == \
            (again.primitive, again.rotation, again.row, again.col)
    assert DQNAgent.read_model_description(path) == {"training_attempts": 5}
    assert DQNAgent.read_model_description(checkpoint.parent) == {}
    # a checkpoint directory still loads as a checkpoint (agent.pt wins when both are there)
    trained.export_model(checkpoint.parent)
    assert DQNAgent.read_checkpoint(checkpoint.parent)["path"].endswith(CHECKPOINT_FILE)
    with pytest.raises(CheckpointError, match="network differs"):
        DQNAgent.load(path, small_config(use_target_mask=True))


def test_export_model_command(tmp_path):
    agent = DQNAgent(small_config())
    run_steps(agent, [1, 2, 3])
    agent.save(tmp_path / "run" / "checkpoints", extra={"attempts": 2, "actions": 2, "pushes": 0})
    done = subprocess.run([sys.executable, "-m", "grasp_cell.cli", "export-model", str(tmp_path / "run"), "--out",
                           str(tmp_path / "model"), "--training-command", "grasp_cell run --attempts 2"],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    card = json.loads((tmp_path / "model" / "model.json").read_text())
    assert card["training_attempts"] == 2 and card["training_command"] == "grasp_cell run --attempts 2"
    assert DQNAgent.read_model_description(tmp_path / "model")["training_attempts"] == 2
    refused = subprocess.run([sys.executable, "-m", "grasp_cell.cli", "export-model", str(tmp_path / "nothing")],
                             cwd=REPO, capture_output=True, text=True, timeout=120)
    assert refused.returncode != 0 and "no checkpoint" in refused.stderr


def test_model_sha256_hashes_the_network_file_a_model_directory_names(tmp_path):
    (tmp_path / "net.pt").write_bytes(b"weights")
    (tmp_path / "model.json").write_text(json.dumps({"file": "net.pt"}))
    expected = hashlib.sha256(b"weights").hexdigest()
    assert model_sha256(tmp_path) == model_sha256(tmp_path / "net.pt") == expected
    assert model_sha256(None) is None and model_sha256(tmp_path / "missing.pt") is None


def evaluate(out: Path, *flags: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "grasp_cell.cli", "evaluate", "--out", str(out), *flags],
                          cwd=REPO, capture_output=True, text=True, timeout=400)


def test_evaluate_end_to_end_over_dds(tmp_path):
    """A frozen network (exported, loaded by policy_node over init_checkpoint) on 2-object clutter: 2 short test runs
    through the real nodes; the documents add up to the outcomes the sim published."""
    agent = DQNAgent(small_config())
    model = agent.export_model(tmp_path / "model")
    out = tmp_path / "eval"
    done = evaluate(out, "--clutter", "2", "--runs", "2", "--model", str(model.parent), "--no-push",
                    "--action-cap", "6")
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    doc = json.loads((out / "evaluation.json").read_text())
    assert doc["runs"] == 2 and doc["objects"] == 2 and doc["policy"] == "learned-no-push"
    assert doc["model"] == str(model.parent)
    for run in doc["per_run"]:
        assert run["pushes"] == 0 and 1 <= run["grasps"] <= 6 and run["grasp_successes"] <= run["grasps"]
        assert run["completed"] == (run["objects_removed"] >= 2)  # cleared, else 10 failures or the cap of 6
    for name in METRICS:
        if doc[name]["mean"] is not None:
            assert 0.0 <= doc[name]["ci95"][0] <= doc[name]["mean"] <= doc[name]["ci95"][1] <= 1.0
    protocol = json.loads((out / "protocol.json").read_text())
    assert protocol["action_cap"] == {"clutter-2-blocks": 6} and protocol["errors"] == []
    assert protocol["model_sha256"] == hashlib.sha256(model.read_bytes()).hexdigest()  # which network, not its folder
    cell = out / "cells" / "clutter-2-blocks-seed1000"
    summary = json.loads((cell / "summary.json").read_text())
    assert summary["node_params"]["policy_node"]["eval"] == "true"
    assert summary["node_params"]["policy_node"]["precision"] == "fp32"  # the same scores on every CPU
    assert set(summary["exit_codes"].values()) == {0}
    assert "loaded checkpoint" in (cell / "logs" / "policy_node.log").read_text()
    assert "| clutter-2-blocks | 2 |" in done.stdout and "run/s" in done.stderr  # table and progress bar

    again = evaluate(out, "--clutter", "2", "--runs", "2", "--model", str(model.parent), "--no-push",
                     "--action-cap", "6")
    assert again.returncode == 0 and "1 already done" in again.stdout  # a finished cell is not rerun
    assert json.loads((out / "evaluation.json").read_text()) == doc
