"""The invisible URDF copies the static backdrop loads: one set per user, shared by every cell, named by
content, so cells side by side agree and a cell killed outright leaves nothing of its own in the temp dir."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import pybullet as p

REPO = Path(__file__).resolve().parents[2]


INVISIBLE_COPIES = ("import os, signal\n"
                    "from grasp_sim_node.backdrop import invisible_urdf\n"
                    "print(invisible_urdf('plane.urdf'), invisible_urdf('franka_panda/panda.urdf'), flush=True)\n"
                    "os.kill(os.getpid(), signal.SIGKILL)\n")  # a cell killed outright: no exit handlers run


def invisible_copies(tempdir: Path) -> list[str]:
    done = subprocess.run([sys.executable, "-c", INVISIBLE_COPIES], env={**os.environ, "TMPDIR": str(tempdir)},
                          capture_output=True, text=True, timeout=120, cwd=REPO)
    assert done.returncode == -signal.SIGKILL, done.stderr
    return done.stdout.split()


def test_cells_share_the_invisible_copies_and_a_killed_one_leaves_nothing_of_its_own(tmp_path):
    first, second = invisible_copies(tmp_path), invisible_copies(tmp_path)
    assert first == second  # the same content under the same names
    shared = tmp_path / f"grasp_cell_urdf-{os.getuid()}"
    assert [entry.name for entry in tmp_path.iterdir()] == [shared.name]
    assert sorted(entry.name for entry in shared.iterdir()) == sorted(
        [Path(first[0]).name, Path(first[1]).name, next(shared.glob("degenerate_triangle-*.obj")).name])
    client = p.connect(p.DIRECT)
    try:
        assert p.getNumJoints(p.loadURDF(first[1], physicsClientId=client), physicsClientId=client) == 12
    finally:
        p.disconnect(client)


def test_a_shared_directory_others_can_write_is_not_used(tmp_path):
    shared = tmp_path / f"grasp_cell_urdf-{os.getuid()}"
    shared.mkdir()
    shared.chmod(0o777)
    copies = invisible_copies(tmp_path)
    assert all(Path(path).parent.name.startswith("grasp_cell_urdf_") for path in copies)  # a private one
    assert not any(shared.iterdir())
