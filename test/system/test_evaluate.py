"""`grasp_cell evaluate` and `export-model` as commands: the export through the CLI, and an evaluation end to end
through the real nodes over DDS (the metrics and the model file alone: test_evaluate_metrics.py,
test_evaluate_model.py)."""

import hashlib
import json
import subprocess
import sys
from pathlib import Path

from grasp_cell.evaluate.benchmark_metrics import METRICS
from policy_node.agent import DQNAgent

from test_policy_agent import run_steps, small_config

REPO = Path(__file__).resolve().parents[2]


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
