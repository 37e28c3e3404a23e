"""The live viewer beside a cell that stops mid-run: real sim and heightmap nodes over DDS, `grasp_cell view` its own
process. It names what never came (no policy runs here), says when the camera falls silent after the sim is
killed, keeps listening, and on Ctrl-C closes a recording that holds what came before."""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("rerun", reason="the view extra (pip install .[view]; make test installs it)")

from grasp_cell.cell.launcher import CellProcesses  # noqa: E402
from rrd_probe import read_rrd  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
SMALL_SIM = {"camera_width": 160, "camera_height": 120, "num_objects": 3, "camera_rate": 2.0}
SILENCE_S = 4


class Lines:
    """A process's output lines as they come, read on a thread."""

    def __init__(self, stream) -> None:
        self.lines: list[str] = []
        self._thread = threading.Thread(target=lambda: self.lines.extend(iter(stream.readline, "")), daemon=True)
        self._thread.start()

    def wait_for(self, text: str, timeout: float) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            found = [line for line in list(self.lines) if text in line]
            if found:
                return found[0]
            time.sleep(0.2)
        raise AssertionError(f"no {text!r} in {timeout:.0f} s:\n{''.join(self.lines)}")


@pytest.mark.timeout(600)
def test_a_cell_that_stops_is_said_and_the_viewer_keeps_going(tmp_path):
    saved = tmp_path / "live.rrd"
    cell = CellProcesses(int(os.environ["ROS_DOMAIN_ID"]), tmp_path / "logs",
                         {"grasp_sim_node": SMALL_SIM, "heightmap_node": {"resolution": 0.004}})
    cell.start()
    viewer = subprocess.Popen([sys.executable, "-m", "grasp_cell.cli", "view", "--save", str(saved),
                               "--silence", str(SILENCE_S)], cwd=REPO, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        out = Lines(viewer.stdout)
        out.wait_for("listening to /", 120)
        # no policy here: what it would publish is named, with what cannot be shown without it
        missing = out.wait_for("no messages on", 180)
        assert "/policy/q_maps (Q maps)" in missing and "/grasp_cell/outcome (outcomes)" in missing
        cell.kill()  # the cell stops mid-run
        silent = out.wait_for("/camera/color/image_raw silent for", 120)
        assert "still listening" in silent
        assert viewer.poll() is None  # it keeps going
    finally:
        cell.stop()
        if viewer.poll() is None:
            os.killpg(viewer.pid, signal.SIGINT)
        viewer.wait(timeout=60)
    assert viewer.returncode == 0, "".join(out.lines)
    assert "grasp_cell view: stopped" in "".join(out.lines)
    entities = read_rrd(saved)
    assert entities["/world/camera/image/rgb"].rows > 0 and entities["/heightmap/depth"].rows > 0
    assert "/outcomes" not in entities


@pytest.mark.timeout(600)
def test_a_viewed_fleet_logs_each_cell_under_its_own_path(tmp_path):
    import csv

    import yaml

    params = tmp_path / "small.yaml"
    params.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"resolution": 0.004}},
                                      "/**/grasp_sim_node": {"ros__parameters": {"camera_width": 160,
                                                                                 "camera_height": 120,
                                                                                 "num_objects": 4}}}))
    result = subprocess.run([sys.executable, "-m", "grasp_cell.cli", "run", "--cells", "2", "--attempts", "1", "--view",
                             "--params", str(params), "--out", str(tmp_path), "--name", "fleet"], cwd=REPO,
                            capture_output=True, text=True, timeout=500)
    assert result.returncode == 0, result.stdout + result.stderr
    run_dir = tmp_path / "fleet"
    with open(run_dir / "outcomes.csv", newline="") as handle:
        outcomes = list(csv.DictReader(handle))
    entities = read_rrd(run_dir / "view.rrd")
    for cell in ("cell_0", "cell_1"):
        assert entities[f"/{cell}/outcomes"].rows == sum(r["cell"] == cell for r in outcomes)
        assert entities[f"/{cell}/q_maps/chosen"].rows >= 1
        assert "Image" in entities[f"/{cell}/world/camera/image/rgb"].archetypes
    assert not any(path.startswith("/world") for path in entities)  # no cell at the root
