"""`grasp_cell run`: the whole cell (real sim, heightmap and policy nodes over DDS) in one
command; 10 attempts leave every file, and --resume continues from the checkpoint to the run's total, here with the
sim in the RealSense layout (realsense-ros' topics and encodings), so the policy's heightmaps come from those."""

import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from cell_contract import names

REPO = Path(__file__).resolve().parents[2]
ATTEMPTS, MORE = 10, 5
SMALL = {  # small images and a coarse grid: the same files and the same resume on a loaded machine
    "/**": {"ros__parameters": {"resolution": 0.004}},
    "/**/grasp_sim_node": {"ros__parameters": {"camera_width": 160, "camera_height": 120, "num_objects": 4}},
}


def run(out: Path, *flags: str) -> subprocess.CompletedProcess:
    params = out / "small.yaml"
    params.write_text(yaml.safe_dump(SMALL))
    return subprocess.run([sys.executable, "-m", "grasp_cell.cli", "run", "--out", str(out), "--name", "cli",
                           "--params", str(params), *flags], cwd=REPO, capture_output=True, text=True, timeout=400)


def test_run_then_resume(tmp_path):
    pytest.importorskip("tf2_msgs.msg", reason="`make` builds tf2_msgs (the RealSense layout's pose is on /tf_static)")
    first = run(tmp_path, "--attempts", str(ATTEMPTS), "--seed", "3")
    assert first.returncode == 0, first.stdout[-2000:] + first.stderr[-3000:]
    run_dir = tmp_path / "cli"
    assert f"{ATTEMPTS} grasp attempts" in first.stdout and "lifted by shape" in first.stdout
    for name in ("attempts.csv", "metrics.csv", "outcomes.csv", "learning_curve.png", "summary.json"):
        assert (run_dir / name).is_file(), name
    assert any((run_dir / "checkpoints").iterdir())
    # every node stopped cleanly: no second signal cut the policy's shutdown checkpoint short
    first_summary = json.loads((run_dir / "summary.json").read_text())
    assert set(first_summary["exit_codes"].values()) == {0}
    assert yaml.safe_load(first_summary["params_file"]["text"]) == SMALL  # the run says how it was configured
    with open(run_dir / "attempts.csv") as handle:
        rows = list(csv.DictReader(handle))
    for column in ("attempt", "primitive", "x", "y", "yaw", "success", "reward", "epsilon", "loss"):
        assert column in rows[0], column
    assert "tqdm" not in first.stdout and "grasp/s" in first.stderr  # the progress bar

    refused = run(tmp_path, "--attempts", "5")
    assert refused.returncode != 0 and "exists" in (refused.stderr + refused.stdout)

    second = run(tmp_path, "--attempts", str(ATTEMPTS + MORE), "--seed", "3", "--resume",  # the run's total
                 "--camera-layout", "realsense")
    assert second.returncode == 0, second.stdout[-2000:] + second.stderr[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    # The sim published on realsense-ros' names only, and heightmap_node read them: the grasps of this leg were
    # decided on heightmaps of bgr8 / 16UC1 millimetre frames
    color, depth = (names.absolute(t) for t in (names.REALSENSE_COLOR_IMAGE, names.REALSENSE_DEPTH_IMAGE))
    sim_ready = [line for line in (run_dir / "logs" / "grasp_sim_node.log").read_text().splitlines() if "cell ready" in line]
    assert f"on {names.absolute(names.COLOR_IMAGE)} and" in sim_ready[0] and "(rgb8, 32FC1)" in sim_ready[0]
    assert f"on {color} and {depth} (bgr8, 16UC1)" in sim_ready[-1], sim_ready
    heightmap_lines = [line for line in (run_dir / "logs" / "heightmap_node.log").read_text().splitlines()
                       if "camera from" in line]
    assert f"camera from {color} and {depth}," in heightmap_lines[-1], heightmap_lines
    assert summary["camera_layout"] == "realsense" and summary["node_params"]["grasp_sim_node"]["camera_layout"] == "realsense"
    assert summary["remaps"] == {"heightmap_node": names.camera_remaps("realsense")[1::2]}
    # outcomes.csv holds both legs; the second ran the rest (and a grasp or two on the wire at the stop)
    assert ATTEMPTS + MORE <= summary["attempts"] <= ATTEMPTS + MORE + 2, summary["attempts"]
    log = (run_dir / "logs" / "policy_node.log").read_text()
    assert "loaded checkpoint" in log
    resumed_at = [int(n) for n in re.findall(r"(\d+) attempts so far", log)][-1]
    assert resumed_at >= ATTEMPTS - 5  # at most the attempts since the last checkpoint are lost


def test_a_subcommand_imports_its_own_module_only():
    """`grasp_cell run` (and `grasp_cell --help`) need neither torch nor PyBullet: other subcommands' modules do."""
    code = ("import sys; from grasp_cell.cli import build_parser; "
            "assert build_parser(only='run').parse_args(['run', '--attempts', '3']).attempts == 3; "
            "build_parser(only=''); print(sorted(m for m in ('torch', 'pybullet') if m in sys.modules))")
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0 and result.stdout.strip() == "[]", result.stdout + result.stderr[-2000:]
    from grasp_cell.cli import build_parser  # without `only`: every subcommand with its arguments

    assert build_parser().parse_args(["baselines", "--algo", "dqn"]).algo == "dqn"


def test_sigterm_stops_the_run_and_every_node_it_started(tmp_path):
    params = tmp_path / "small.yaml"
    params.write_text(yaml.safe_dump(SMALL))
    run_dir = tmp_path / "term"
    runner = subprocess.Popen([sys.executable, "-m", "grasp_cell.cli", "run", "--out", str(tmp_path), "--name", "term",
                               "--params", str(params), "--attempts", "1000"], cwd=REPO,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        attempts = run_dir / "attempts.csv"
        while time.monotonic() < deadline and not (attempts.is_file() and len(attempts.read_text().splitlines()) > 2):
            time.sleep(0.5)
        assert attempts.is_file(), "the cell never acted"
        nodes = nodes_of(run_dir)
        assert len(nodes) >= 3, nodes  # the sim, the heightmap node and the policy
        runner.send_signal(signal.SIGTERM)
        out, err = runner.communicate(timeout=120)
        assert "interrupted" in out + err
        time.sleep(1.0)
        assert nodes_of(run_dir) == [], "nodes were left behind"
        assert (run_dir / "summary.json").is_file()  # the run was closed, not cut off
    finally:
        if runner.poll() is None:
            runner.kill()


def nodes_of(run_dir: Path) -> list[int]:
    """PIDs of live processes that write their output into the run's logs/ (every node the run started)."""
    found = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            output = os.readlink(f"/proc/{pid}/fd/1")
            state = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0]
        except (OSError, IndexError):
            continue
        if output.startswith(str(run_dir / "logs")) and state != "Z":
            found.append(int(pid))
    return found
