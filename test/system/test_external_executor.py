"""`grasp_cell run --executor external`: the whole cell driven as a real one is. policy_node only answers its
service and learns; cell_executor asks it, checks the candidates, forwards them to the sim's primitives and waits
for outcome and next state. Every executed action is learnt once, and the runner counts the attempts.
(The limits and the refusals, which a run on random scenes exercises only by chance: test/nodes/test_cell_executor.py.)"""

import csv
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[2]
ATTEMPTS = 8
PARAMS = {
    "/**": {"ros__parameters": {"resolution": 0.004}},
    "/**/grasp_sim_node": {"ros__parameters": {"camera_width": 160, "camera_height": 120, "num_objects": 4}},
}


def rows(path: Path) -> list[dict]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def test_an_external_executor_runs_the_cell_and_the_policy_learns_every_action_once(tmp_path):
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(PARAMS))
    result = subprocess.run([sys.executable, "-m", "grasp_cell.cli", "run", "--executor", "external", "--out",
                             str(tmp_path), "--name", "ext", "--params", str(params), "--attempts", str(ATTEMPTS),
                             "--seed", "3"], cwd=REPO, capture_output=True, text=True, timeout=500)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-3000:]
    run_dir = tmp_path / "ext"
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["exit_codes"] == {"grasp_sim_node": 0, "heightmap_node": 0, "policy_node": 0, "cell_executor": 0}
    assert summary["node_params"]["policy_node"]["drive_cell"] == "false"
    assert summary["attempts"] == ATTEMPTS  # the executor stops at the run's total: no grasp on the wire at the stop

    outcomes = rows(run_dir / "outcomes.csv")
    assert outcomes and all(o["executed"] == "1" for o in outcomes), "the sim rejected a command the executor sent"
    assert sum(o["primitive"] == "grasp" for o in outcomes) == ATTEMPTS

    log = (run_dir / "logs" / "cell_executor.log").read_text()
    counts = re.findall(r"stopped: (\{.*\})", log)  # its counts, logged at the stop
    assert counts, log[-2000:]
    counts = yaml.safe_load(counts[-1])
    # the runner stops the cell on the last DiagnosticArray outcome, which the sim publishes before its typed copy
    assert len(outcomes) - 1 <= counts["executed"] <= len(outcomes)
    assert ATTEMPTS - 1 <= counts["grasps"] <= ATTEMPTS
    assert counts["skipped"] == 0  # the executor's box is the heightmaps' workspace: every candidate lies inside

    learnt = rows(run_dir / "attempts.csv")
    executed = [r for r in learnt if r["executed"] == "1"]
    refused = [r for r in learnt if r["executed"] == "0"]
    # each executed action learnt once, from its own outcome (the last one may still wait for s' at the stop)
    keys = [(r["outcome_stamp_ns"], r["primitive"], round(float(r["x"]), 3)) for r in executed]
    assert len(set(keys)) == len(keys), "an action was learnt twice"
    by_outcome = {(o["stamp_ns"], o["primitive"], round(float(o["x"]), 3)) for o in outcomes}
    assert set(keys) <= by_outcome
    assert len(outcomes) - 1 <= len(executed) <= len(outcomes)
    grasp_numbers = [int(r["attempt"]) for r in executed if r["primitive"] == "grasp"]
    assert grasp_numbers == list(range(1, len(grasp_numbers) + 1))
    assert refused == []
    # and it learnt: updates ran, the replay memory holds every step, a checkpoint was written
    assert any(math.isfinite(float(r["loss"])) for r in learnt)
    assert max(int(r["replay_size"]) for r in learnt) == len(learnt)
    assert any((run_dir / "checkpoints").iterdir())
