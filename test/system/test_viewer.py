"""`grasp_cell view` on a real cell: `grasp_cell run --view --record` (real sim, heightmap and policy over DDS, the
viewer its own process) and what it left, read back with Rerun's reader; the same run from its bag and its run
directory; a bag with missing topics, a run directory without Q maps, a fleet's bag; the web viewer in real
headless Chromium."""

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

pytest.importorskip("rerun", reason="the view extra (pip install .[view]; make test installs it)")

from rrd_probe import read_rrd  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.timeout(900)  # the module's one real run comes first, then Chromium (a minute to load)
ATTEMPTS = 2
SMALL = {  # small images and a coarse grid: every topic, cheaply, on a loaded machine
    "/**": {"ros__parameters": {"resolution": 0.004}},
    "/**/grasp_sim_node": {"ros__parameters": {"camera_width": 160, "camera_height": 120, "num_objects": 4}},
}
GRID = 112  # 0.448 m at 4 mm
COLOURFUL = 0.008  # the share of strongly coloured pixels above which a screenshot shows the cell's images


def cli(*args, timeout=400) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "grasp_cell.cli", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout)


def rows(path: Path) -> list[dict]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


@pytest.fixture(scope="module")
def viewed_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("viewed")
    params = out / "small.yaml"
    params.write_text(yaml.safe_dump(SMALL))
    result = cli("run", "--attempts", str(ATTEMPTS), "--view", "--record", "--seed", "3", "--out", str(out),
                 "--name", "run", "--params", str(params))
    assert result.returncode == 0, result.stdout + result.stderr
    assert "web viewer at http://127.0.0.1:" in result.stderr
    return out / "run"


def executed(run_dir: Path) -> list[dict]:
    return [r for r in rows(run_dir / "outcomes.csv") if r["executed"] == "1"]


def test_the_live_recording_holds_every_stream_and_one_outcome_and_q_map_per_action(viewed_run):
    entities = read_rrd(viewed_run / "view.rrd")
    actions = executed(viewed_run)
    assert len([r for r in actions if r["primitive"] == "grasp"]) == ATTEMPTS
    kinds = {
        "/world/camera/image/rgb": "Image", "/world/camera/image/depth": "DepthImage", "/world/camera/image": "Pinhole",
        "/world/camera": "Transform3D", "/world/points": "Points3D", "/world/workspace": "Boxes3D",
        "/world/scene": "Boxes3D", "/world/action": "Arrows3D", "/world/tf/panda_hand": "TransformAxes3D",
        "/heightmap/color": "Image", "/heightmap/depth": "DepthImage", "/heightmap/color/action": "Points2D",
        "/q_maps/grasp": "Image", "/q_maps/push": "Image", "/q_maps/chosen": "Image", "/outcomes": "TextLog",
        "/outcomes/success_rate": "Scalars", "/metrics/loss": "Scalars", "/metrics/epsilon": "Scalars",
    }
    for entity, kind in kinds.items():
        assert entity in entities and kind in entities[entity].archetypes, (entity, sorted(entities))
    rgb = entities["/world/camera/image/rgb"].values["format"][0]
    assert (rgb["width"], rgb["height"]) == (160, 120)
    assert entities["/world/camera/image"].values["resolution"][0] == [160.0, 120.0]
    assert all((f["width"], f["height"]) == (GRID, GRID) for f in entities["/q_maps/chosen"].values["format"])
    assert all(n > 0 for n in entities["/world/points"].lengths["positions"])
    for entity in ("/heightmap/color", "/q_maps/chosen", "/outcomes", "/world/points"):
        assert {"sim_time", "attempt"} <= entities[entity].timelines
    # one outcome line per outcome, one Q map per executed action (the policy decides once more than it executes)
    assert entities["/outcomes"].rows == len(rows(viewed_run / "outcomes.csv"))
    assert len(actions) <= entities["/q_maps/chosen"].rows <= len(actions) + 1
    assert entities["/outcomes/grasp_success"].values["scalars"] == [float(r["success"] == "true") for r in actions
                                                                     if r["primitive"] == "grasp"]
    assert max(entities["/outcomes"].times["attempt"]) == ATTEMPTS
    viewer_log = (viewed_run / "logs" / "viewer.log").read_text()
    assert "grasp_cell view: stopped" in viewer_log
    # the first decision waited for the viewer's Q-map reader (a loaded machine can match it after that decision)
    assert json.loads((viewed_run / "summary.json").read_text())["node_params"]["policy_node"]["q_map_listeners"] == 1
    assert "deciding without them" not in (viewed_run / "logs" / "policy_node.log").read_text()


def test_an_evaluation_with_view_records_each_cell_beside_it(tmp_path):
    """`grasp_cell evaluate --view`: the viewer beside the evaluation's cell, its recording in the cell's directory."""
    params = tmp_path / "small.yaml"  # --clutter's num_objects wins over the node-named one here
    params.write_text(yaml.safe_dump({"/**/grasp_sim_node": {"ros__parameters": {"camera_width": 160,
                                                                                  "camera_height": 120,
                                                                                  "num_objects": 6}}}))
    out = tmp_path / "eval"
    result = cli("evaluate", "--clutter", "1", "--runs", "1", "--policy", "heuristic", "--view", "--params",
                 str(params), "--out", str(out))
    assert result.returncode == 0, result.stdout + result.stderr
    assert "grasp_cell evaluate: web viewer at http://127.0.0.1:" in result.stderr  # the command it runs under
    assert "grasp_cell run:" not in result.stderr
    cell = out / "cells" / "clutter-1-blocks-seed1000"
    assert "cell ready: 1 objects" in (cell / "logs" / "grasp_sim_node.log").read_text()  # --clutter 1, not the YAML's 6
    outcomes = rows(cell / "outcomes.csv")
    entities = read_rrd(cell / "view.rrd")
    assert entities["/outcomes"].rows == len(outcomes) >= 1
    assert "Image" in entities["/world/camera/image/rgb"].archetypes
    assert json.loads((cell / "summary.json").read_text())["view"]["exit_code"] == 0
    assert "grasp_cell view: stopped" in (cell / "logs" / "viewer.log").read_text()


def test_the_run_directory_and_its_bag_give_the_same_outcomes(viewed_run, tmp_path):
    saved = tmp_path / "offline.rrd"
    result = cli("view", str(viewed_run), "--save", str(saved))
    assert result.returncode == 0, result.stdout + result.stderr
    entities = read_rrd(saved)
    outcomes = rows(viewed_run / "outcomes.csv")
    # the bag's outcome topic, not outcomes.csv's copy of it as well
    assert entities["/outcomes"].rows == len(outcomes)
    assert "read bag, outcomes.csv, attempts.csv" in result.stdout
    assert "Image" in entities["/heightmap/color"].archetypes and "Image" in entities["/world/camera/image/rgb"].archetypes
    assert entities["/world/action"].rows >= len(executed(viewed_run))
    # `grasp_cell record` keeps no Q maps or point cloud: said, and the rest shown
    assert "no messages on /camera/points (the point cloud)" in result.stdout
    assert "/policy/q_maps (Q maps)" in result.stdout
    assert "/q_maps/chosen" not in entities


def test_a_run_directory_without_bag_or_q_maps_says_so_and_shows_its_tables(viewed_run, tmp_path):
    tables = tmp_path / "tables"
    tables.mkdir()
    for name in ("outcomes.csv", "attempts.csv"):
        shutil.copy(viewed_run / name, tables / name)
    saved = tmp_path / "tables.rrd"
    result = cli("view", str(tables), "--save", str(saved))
    assert result.returncode == 0, result.stdout + result.stderr
    assert "no bag, so no Q maps" in result.stdout
    entities = read_rrd(saved)
    assert entities["/outcomes"].rows == len(rows(viewed_run / "outcomes.csv"))
    assert entities["/metrics/epsilon"].rows == len(rows(viewed_run / "attempts.csv"))
    assert "/q_maps/chosen" not in entities and "/world/camera/image/rgb" not in entities


def test_a_fleets_bag_gives_each_cell_its_own_tree(viewed_run, tmp_path):
    from rosbags.rosbag2 import Reader, Writer

    from grasp_cell.bags.record import TYPESTORE, known_type

    bag = next(p for p in viewed_run.iterdir() if p.name == "bag")
    fleet_bag = tmp_path / "fleet"
    with Reader(bag) as reader, Writer(fleet_bag, version=8) as writer:
        # the cell's own types (the typed outcome) join the typestore as the recorder registers them
        assert [why for why in map(known_type, {c.msgtype for c in reader.connections}) if why] == []
        for cell in ("cell_0", "cell_1"):  # the one cell's messages under two namespaces; cell_1 without its camera
            conns = {c.id: writer.add_connection(f"/{cell}{c.topic}", c.msgtype, typestore=TYPESTORE)
                     for c in reader.connections if not (cell == "cell_1" and c.topic.startswith("/camera"))}
            for connection, timestamp, raw in reader.messages():
                if connection.id in conns:
                    writer.write(conns[connection.id], timestamp, raw)
    saved = tmp_path / "fleet.rrd"
    result = cli("view", str(fleet_bag), "--save", str(saved))
    assert result.returncode == 0, result.stdout + result.stderr
    entities = read_rrd(saved)
    outcomes = len(rows(viewed_run / "outcomes.csv"))
    assert entities["/cell_0/outcomes"].rows == entities["/cell_1/outcomes"].rows == outcomes
    assert "/cell_0/world/camera/image/rgb" in entities and "/cell_1/world/camera/image/rgb" not in entities
    assert "cell_1: no messages on /camera/color/image_raw (camera colour)" in result.stdout


@pytest.mark.timeout(1500)  # the run, then Chromium's software renderer: minutes on a loaded machine
def test_the_web_viewer_shows_the_run_in_headless_chromium_and_stops_cleanly(viewed_run, tmp_path):
    pytest.importorskip("playwright", reason="the view-test extra (make test installs it)")
    from web_probe import chromium, colourful_fraction, pixel_spread, screenshots

    if chromium() is None:
        pytest.skip("no chromium (make view-deps installs Debian's)")
    viewer = subprocess.Popen([sys.executable, "-m", "grasp_cell.cli", "view", str(viewed_run), "--web"], cwd=REPO,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        address, said = None, []
        deadline = time.monotonic() + 120
        while address is None and time.monotonic() < deadline:
            line = viewer.stdout.readline()
            said.append(line)
            if "web viewer at " in line:
                address = line.split("web viewer at ", 1)[1].strip()
        assert address, "".join(said)
        while not any("serving until Ctrl-C" in line for line in said):  # the files are read
            said.append(viewer.stdout.readline())
            assert viewer.poll() is None, "".join(said)
        viewed = tmp_path / "viewed.png"
        # Rerun's splash and its welcome screen (no recording) are greys with a touch of blue: 0.3 % of their
        # pixels count as colourful, against 1.4 % for docs/viewer.png (a real run's camera image and heightmaps)
        errors = screenshots([(address, viewed)], until=lambda png: colourful_fraction(png) > COLOURFUL)
        assert pixel_spread(viewed) > 20.0, "blank page"
        assert colourful_fraction(viewed) > COLOURFUL, f"no camera image, heightmap or colour map on the page: {errors}"
    finally:
        if viewer.poll() is None:
            os.killpg(viewer.pid, signal.SIGINT)
        out, _ = viewer.communicate(timeout=60)
    assert viewer.returncode == 0, out
    assert "grasp_cell view: stopped" in out
