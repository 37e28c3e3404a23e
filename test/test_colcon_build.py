"""The package builds the ROS way: colcon build puts the executables where `ros2 run` looks."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
EXECUTABLES = ("grasp_sim_node", "heightmap_node", "policy_node", "grasp_cell")


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory):
    colcon = shutil.which("colcon") or str(Path(sys.executable).with_name("colcon"))
    if not Path(colcon).exists():
        pytest.fail("colcon is not installed: `make test` installs colcon-core from requirements.txt")
    workspace = tmp_path_factory.mktemp("colcon_ws")
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=REPO, check=True,
                           capture_output=True, text=True).stdout.split()
    for name in files:
        source = REPO / name
        if source.is_file():
            target = workspace / "src" / "grasp_cell" / name
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target)
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    result = subprocess.run([colcon, "build", "--event-handlers", "console_direct-"], cwd=workspace,
                            env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return workspace / "install" / "grasp_cell"


def test_executables_are_where_ros2_run_looks(colcon_install):
    lib = colcon_install / "lib" / "grasp_cell"
    for name in EXECUTABLES:
        assert (lib / name).is_file() and os.access(lib / name, os.X_OK), name
    assert (colcon_install / "share" / "ament_index" / "resource_index" / "packages" / "grasp_cell").is_file()
    assert (colcon_install / "share" / "grasp_cell" / "package.xml").is_file()
    assert (colcon_install / "share" / "grasp_cell" / "config" / "fastdds_shm.xml").is_file()


def test_installed_executables_run(colcon_install):
    site = next((colcon_install / "lib").glob("python3*/site-packages"))
    env = dict(os.environ, PYTHONPATH=str(site), AMENT_PREFIX_PATH=str(colcon_install))
    for name in EXECUTABLES:
        result = subprocess.run([str(colcon_install / "lib" / "grasp_cell" / name), "--help"], cwd="/",
                                env=env, capture_output=True, text=True, timeout=60)
        assert result.returncode == 0, f"{name}: {result.stderr[-2000:]}"
        assert result.stdout.strip(), name
