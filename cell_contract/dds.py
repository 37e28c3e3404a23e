"""DDS environment of the cell: the shared-memory profile, a private domain per cell, and the removal of the
shared-memory files that participants killed outright leave behind."""

from __future__ import annotations

import fcntl
import os
import re
import tempfile
import time
from pathlib import Path

PROFILE_NAME = "fastdds_shm.xml"


def fastdds_profile_path() -> Path | None:
    """The shipped Fast DDS profile: the source checkout's config/, else the ament share dir."""
    source_copy = Path(__file__).resolve().parents[1] / "config" / PROFILE_NAME
    if source_copy.is_file():
        return source_copy
    try:
        from ament_index_python.packages import get_package_share_directory

        installed = Path(get_package_share_directory("grasp_cell")) / "config" / PROFILE_NAME
        return installed if installed.is_file() else None
    except Exception:  # not on an ament path (plain pip install without share/)
        return None


def cell_environment(domain_id: int | None = None, base: dict | None = None) -> dict:
    """Environment for node subprocesses: own domain, localhost discovery, SHM profile.

    Settings the user already exported win, so `grasp_cell run` can be pointed across
    machines by exporting ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET (see docs/reliability.md).
    """
    env = dict(os.environ if base is None else base)
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    profile = fastdds_profile_path()
    if profile is not None:
        env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(profile))
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


DOMAIN_LOCK_DIR = Path(tempfile.gettempdir()) / "grasp_cell_domains"
_held_domain_locks: dict[int, object] = {}  # kept open for the life of the process


def private_domain_id() -> int:
    """A DDS domain id in 1..200 that no other grasp_cell process on this host holds.

    Claimed with an exclusive flock on a file per id, released when the process exits, so
    parallel test runs and cells never share a domain (ids collide by chance otherwise).
    """
    DOMAIN_LOCK_DIR.mkdir(parents=True, exist_ok=True)
    start = (os.getpid() * 7919) % 200
    for offset in range(200):
        domain = 1 + (start + offset) % 200
        if domain in _held_domain_locks:
            continue
        handle = open(DOMAIN_LOCK_DIR / f"{domain}.lock", "a")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _held_domain_locks[domain] = handle
        return domain
    raise RuntimeError(f"all DDS domains 1..200 are held by grasp_cell processes ({DOMAIN_LOCK_DIR})")


SHM_DIR = Path("/dev/shm")  # where Fast DDS keeps its segments on Linux
_SEGMENT_LOCK = re.compile(r"^fastrtps_[0-9a-z]{16}_el$")


def remove_dead_shm_segments(min_age_s: float = 10.0, directory: Path = SHM_DIR) -> int:
    """Remove the Fast DDS shared-memory segments whose participant is gone; returns how many.

    Each participant holds an exclusive flock on the `_el` file beside each of its segments for as long as it
    lives, and removes both when it closes. A process killed outright (SIGKILL, the OOM killer) leaves them
    behind, a few MB of RAM each, until someone removes them: Fast DDS's own `fastdds shm clean` does this
    check, and the pip wheels do not ship it. A lock file that nobody holds marks such a segment. Only this
    user's files, and only lock files older than `min_age_s`, are touched: a participant starting at this
    moment may not hold the lock on its new file yet. Best effort: an error leaves the file where it is."""
    try:
        names = os.listdir(directory)
    except OSError:
        return 0
    removed = 0
    now = time.time()
    for name in names:
        if not _SEGMENT_LOCK.match(name):
            continue
        lock_path = directory / name
        try:
            info = lock_path.stat()
            if info.st_uid != os.getuid() or now - info.st_mtime < min_age_s:
                continue
            handle = open(lock_path, "rb")  # never creates one: a lock file gone meanwhile is simply skipped
        except OSError:
            continue
        with handle:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                continue  # held: its participant is alive
            for path in (directory / name[:-len("_el")], lock_path):  # the segment, then its lock
                try:
                    path.unlink()
                except FileNotFoundError:
                    pass
                except OSError:
                    break
            else:
                removed += 1
    return removed
