"""The README's ROS way, run as written: colcon build, source install/setup.bash, the executables found
through the ament index (where `ros2 run` looks), and a node started from there."""

import argparse
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
EXECUTABLES = ("grasp_sim_node", "heightmap_node", "policy_node", "scripted_policy_node", "cell_executor", "grasp_cell")


def readme_ros_way() -> list[str]:
    """The command lines of the README's pip-wheel block (the ```bash block under "The ROS way")."""
    section = (REPO / "README.md").read_text().split("\n## The ROS way\n", 1)[1].split("\n## ", 1)[0]
    block = section.split("```bash\n", 1)[1].split("```", 1)[0]
    return [line for line in block.splitlines() if line.strip()]


def bash(lines: list[str]) -> list[str]:
    return ["bash", "-c", "set -e\n" + "\n".join(lines)]  # no -u: setup.bash reads unset variables, as shells allow


@pytest.fixture(scope="module")
def readme_workspace(tmp_path_factory):
    """A fresh checkout (the repository's files, its venv linked in as `make` leaves it) where the README's
    build lines ran; returns the lines, the checkout and what they left in the environment."""
    venv = Path(sys.prefix)
    if not (venv / "bin" / "activate").is_file() or not (venv / "bin" / "colcon").is_file():
        pytest.fail("run the tests from the venv that `make test` builds (colcon, colcon-bash from requirements.txt)")
    checkout = tmp_path_factory.mktemp("checkout") / "grasp_cell"
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=REPO, check=True,
                           capture_output=True, text=True).stdout.split()
    for name in files:
        source = REPO / name
        if source.is_file():
            target = checkout / name
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target)
    (checkout / ".venv").symlink_to(venv)
    lines = readme_ros_way()
    setup = lines[:-1]
    assert any(line.startswith("colcon build") for line in setup), lines
    result = subprocess.run(bash(setup + ['echo "GRASP_CELL_LIB=$GRASP_CELL_LIB"', 'echo "AMENT_PREFIX_PATH=$AMENT_PREFIX_PATH"']),
                            cwd=checkout, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    found = dict(re.findall(r"^(GRASP_CELL_LIB|AMENT_PREFIX_PATH)=(.*)$", result.stdout, re.MULTILINE))
    return {"lines": lines, "setup": setup, "checkout": checkout, "lib": Path(found["GRASP_CELL_LIB"]),
            "ament_prefix_path": found["AMENT_PREFIX_PATH"], "install": checkout.parent / "grasp_ws" / "install"}


def test_setup_bash_puts_the_package_in_the_ament_index(readme_workspace):
    install = readme_workspace["install"]
    assert (install / "setup.bash").is_file() and (install / "setup.sh").is_file()
    assert str(install / "grasp_cell") in readme_workspace["ament_prefix_path"].split(os.pathsep)
    assert readme_workspace["lib"] == install / "grasp_cell" / "lib" / "grasp_cell"


def test_executables_are_where_ros2_run_looks(readme_workspace):
    prefix = readme_workspace["install"] / "grasp_cell"
    for name in EXECUTABLES:
        executable = readme_workspace["lib"] / name
        assert executable.is_file() and os.access(executable, os.X_OK), name
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / "grasp_cell").is_file()
    assert (prefix / "share" / "grasp_cell" / "package.xml").is_file()
    assert (prefix / "share" / "grasp_cell" / "config" / "fastdds_shm.xml").is_file()


def test_installed_executables_run(readme_workspace):
    for name in EXECUTABLES:
        result = subprocess.run(bash(readme_workspace["setup"] + [f'"$GRASP_CELL_LIB/{name}" --help']),
                                cwd=readme_workspace["checkout"], capture_output=True, text=True, timeout=120)
        assert result.returncode == 0, f"{name}: {result.stderr[-2000:]}"
        assert result.stdout.strip(), name


def test_the_readmes_node_line_starts_the_node(readme_workspace, tmp_path):
    node_line = readme_workspace["lines"][-1]
    assert node_line.startswith("$GRASP_CELL_LIB/heightmap_node"), node_line
    log = tmp_path / "heightmap_node.log"
    with open(log, "w") as out:
        process = subprocess.Popen(bash(readme_workspace["setup"] + ["exec " + node_line]), cwd=readme_workspace["checkout"],
                                   stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while "heightmaps 224x224" not in log.read_text() and process.poll() is None and time.monotonic() < deadline:
            time.sleep(0.5)
        assert "heightmaps 224x224" in log.read_text(), log.read_text()[-3000:]
        assert "-0.003" in log.read_text(), log.read_text()[-3000:]  # the README's parameter reached the node
        os.killpg(process.pid, signal.SIGINT)
        assert process.wait(timeout=30) == 0, log.read_text()[-3000:]
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()


def readme_full_install() -> list[str]:
    """The command lines of the README's full-install block (the ``` block under "On a full ROS 2 Jazzy install")."""
    section = (REPO / "README.md").read_text().split("\nOn a full ROS 2 Jazzy install", 1)[1]
    block = section.split("```\n", 1)[1].split("```", 1)[0]
    return [line for line in block.splitlines() if line.strip()]


def test_the_full_install_lines_give_colcon_the_interface_package(tmp_path):
    """colcon finds no package inside another: the README's lines link grasp_cell_interfaces into the workspace,
    where colcon finds it (an ament_cmake package) beside grasp_cell, and orders it first (grasp_cell uses it)."""
    from colcon_core.package_augmentation import augment_packages
    from colcon_core.package_discovery import add_package_discovery_arguments, discover_packages
    from colcon_core.package_identification import get_package_identification_extensions
    from colcon_core.topological_order import topological_order_packages

    lines = readme_full_install()
    build = next(i for i, line in enumerate(lines) if "colcon build" in line)
    lines = lines[:build] + [lines[build].split("colcon build")[0].rstrip(" &")]  # up to the build itself
    checkout = tmp_path / "checkout"  # what colcon reads of the checkout: the package manifests
    checkout.mkdir()
    for name in ("package.xml", "setup.py", "setup.cfg", "interfaces"):
        (shutil.copytree if (REPO / name).is_dir() else shutil.copy2)(REPO / name, checkout / name)
    result = subprocess.run(bash(lines), cwd=checkout, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr[-2000:]
    parser = argparse.ArgumentParser()
    add_package_discovery_arguments(parser)
    found = discover_packages(parser.parse_args(["--base-paths", str(tmp_path / "grasp_ws" / "src")]),
                              get_package_identification_extensions())
    assert {(d.name, d.type) for d in found} == {("grasp_cell", "ros.ament_python"),
                                                 ("grasp_cell_interfaces", "ros.ament_cmake")}
    augment_packages(found)  # their dependencies, from package.xml
    assert [d.descriptor.name for d in topological_order_packages(found)] == ["grasp_cell_interfaces", "grasp_cell"]
