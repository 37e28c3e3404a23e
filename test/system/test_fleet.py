"""A fleet over real DDS: two namespaced cells (real sims and heightmap nodes) and one learner
(policy_node with cells = 2), through `grasp_cell run --cells 2`. A cell killed mid-primitive does not stop
the other nor the learner and is picked up when it comes back; decisions never cross cells; a learner
restarted with --resume picks both cells up where they were."""

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[2]
SMALL = {  # small images and a coarse grid keep two cells and a learner light on a loaded machine
    "/**": {"ros__parameters": {"resolution": 0.004}},
    "/**/grasp_sim_node": {"ros__parameters": {"camera_width": 160, "camera_height": 120, "num_objects": 4}},
    "/**/policy_node": {"ros__parameters": {"grasp_only": True, "checkpoint_every": 2, "outcome_timeout": 60.0}},
}


def run(tmp_path: Path, *flags: str) -> subprocess.CompletedProcess:
    params = tmp_path / "small.yaml"
    params.write_text(yaml.safe_dump(SMALL))
    return subprocess.run([sys.executable, "-m", "grasp_cell.cli", "run", "--out", str(tmp_path), "--name", "fleet",
                           "--cells", "2", "--params", str(params), "--seed", "4", *flags],
                          cwd=REPO, capture_output=True, text=True, timeout=900)


def rows(path: Path) -> list[dict]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def test_two_cells_one_learner_survive_a_killed_cell_and_a_resumed_learner(tmp_path):
    first = run(tmp_path, "--attempts", "4", "--kill-cell-every", "3", "--updates-per-attempt", "0.5")
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    run_dir = tmp_path / "fleet"
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["error"] is None and set(summary["exit_codes"].values()) <= {0}
    assert {k: v["attempts"] >= 4 for k, v in summary["per_cell"].items()} == {"cell_0": True, "cell_1": True}
    assert "att_s" in first.stderr and "cell_0" in first.stderr  # the progress bar, per cell and in total

    # two kills, mid-primitive: each cell still short of its attempts at a kill made grasps after it, so the other
    # cell and the learner went on, and a killed cell was picked up again when it came back
    kills = summary["cell_kills"]
    assert len(kills) == 2 and any(k["mid_primitive"] for k in kills), kills
    outcomes = rows(run_dir / "outcomes.csv")

    def grasps(cell, chunk):
        return sum(1 for r in chunk if r["cell"] == cell and r["primitive"] == "grasp" and r["executed"] == "1")

    for kill in kills:
        before, after = outcomes[:kill["at_outcome"]], outcomes[kill["at_outcome"]:]
        for cell in ("cell_0", "cell_1"):
            if grasps(cell, before) < 4:
                assert grasps(cell, after) >= 1, (cell, kill)
    assert any(grasps(k["cell"], outcomes[:k["at_outcome"]]) < 4 for k in kills)  # a victim that had to come back

    # decisions never cross cells: every executed grasp the learner learnt is one its own cell's sim executed
    attempts = rows(run_dir / "attempts.csv")
    assert list(attempts[0])[0] == "cell"
    assert {r["cell"] for r in attempts} == {"cell_0", "cell_1"}
    executed = {}
    for r in outcomes:
        if r["executed"] == "1":
            executed.setdefault(r["cell"], []).append((float(r["x"]), float(r["y"])))
    for r in attempts:
        if r["executed"] != "1":
            continue
        x, y = float(r["x"]), float(r["y"])
        assert any(math.isclose(x, a, abs_tol=1e-4) and math.isclose(y, b, abs_tol=1e-4) for a, b in executed[r["cell"]]), r
        other = "cell_1" if r["cell"] == "cell_0" else "cell_0"
        assert not any(math.isclose(x, a, abs_tol=1e-6) and math.isclose(y, b, abs_tol=1e-6)
                       for a, b in executed.get(other, []))
    assert [int(r["action"]) for r in attempts] == list(range(1, len(attempts) + 1))
    learner = summary["learner"]
    assert float(learner["updates_per_attempt"]) == 0.5 and int(learner["steps_learnt"]) > 0

    # the learner restarted with --resume: both cells go on from their counters
    second = run(tmp_path, "--attempts", "6", "--resume")
    assert second.returncode == 0, second.stdout[-3000:] + second.stderr[-3000:]
    log = (run_dir / "logs" / "policy_node.log").read_text()
    assert "loaded checkpoint" in log
    resumed = rows(run_dir / "attempts.csv")
    assert len(resumed) > len(attempts)
    per_cell = {c: sum(1 for r in resumed if r["cell"] == c and r["primitive"] == "grasp" and r["executed"] == "1")
                for c in ("cell_0", "cell_1")}
    assert all(count >= 6 for count in per_cell.values()), per_cell  # max_attempts per cell, counted across the resume
    assert [int(r["action"]) for r in resumed] == list(range(1, len(resumed) + 1))
