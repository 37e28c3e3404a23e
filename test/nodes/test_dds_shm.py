"""Shared-memory segments of a node killed outright: left behind by Fast DDS, removed by the cell, while a live
node's segments are never touched. Real nodes, the shipped SHM profile, /dev/shm itself."""

import os
import signal
import time
from pathlib import Path

import pytest

from cell_contract.dds import SHM_DIR, remove_dead_shm_segments
from node_process import node_process, wait_for

pytestmark = pytest.mark.skipif(not SHM_DIR.is_dir(), reason="no /dev/shm")


def segments_of(pid: int) -> set[Path]:
    """The files (segment and `_el` lock) of every Fast DDS segment whose lock process `pid` holds, once both
    files exist (/proc/locks names the lock's holder and inode)."""
    held = set()
    for line in Path("/proc/locks").read_text().splitlines():
        fields = line.split()
        if len(fields) > 5 and fields[1] == "FLOCK" and fields[3] == "WRITE" and fields[4] == str(pid):
            held.add(int(fields[5].split(":")[2]))
    files = set()
    for lock in SHM_DIR.glob("fastrtps_*_el"):
        segment = lock.with_name(lock.name[:-len("_el")])
        try:
            if "port" not in lock.name and lock.stat().st_ino in held and segment.exists():
                files |= {lock, segment}
        except FileNotFoundError:
            pass
    return files


def test_a_killed_nodes_segments_are_removed_and_a_live_nodes_are_kept():
    with node_process("heightmap_node.node") as live, node_process("heightmap_node.node") as doomed:
        assert wait_for(lambda: segments_of(live.pid) and segments_of(doomed.pid), 60)
        live_files, doomed_files = segments_of(live.pid), segments_of(doomed.pid)

        os.killpg(doomed.pid, signal.SIGKILL)
        doomed.wait()
        assert all(path.exists() for path in doomed_files)  # Fast DDS leaves them: nobody closed them
        remove_dead_shm_segments(min_age_s=3600)
        assert all(path.exists() for path in doomed_files)  # too young to be touched

        locks = [path for path in doomed_files if path.name.endswith("_el")]
        time.sleep(max(0.0, 2.0 - min(time.time() - lock.stat().st_mtime for lock in locks)))
        assert remove_dead_shm_segments(min_age_s=2.0) >= len(locks)
        assert not any(path.exists() for path in doomed_files)
        assert all(path.exists() for path in live_files)  # held: its node is alive
        assert live.poll() is None
