"""What a running process holds, read from /proc: its resident memory and its open descriptors (the fleet's
learner sampling, the soak)."""

from __future__ import annotations

import os


def read_proc(path: str) -> str | None:
    """A /proc file's text (None once its process is gone)."""
    try:
        with open(path, "rb") as handle:
            return handle.read().decode(errors="replace")
    except OSError:
        return None


def rss_kb(pid: int) -> int | None:
    """VmRSS of a process in kB (None once it is gone)."""
    status = read_proc(f"/proc/{pid}/status")
    for line in (status or "").splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return None


def fd_count(pid: int) -> int | None:
    try:
        return len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return None
