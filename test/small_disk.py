"""A real small file system for the full-disk tests: a tmpfs of a given size, and a way to fill it.

Mounting needs root (CAP_SYS_ADMIN); elsewhere the tests that use it are skipped, saying why.
"""

from __future__ import annotations

import errno
import os
import subprocess
from contextlib import contextmanager
from pathlib import Path

import pytest

PAGE = os.sysconf("SC_PAGE_SIZE")


@contextmanager
def small_disk(mount_point: Path, size: str):
    """A tmpfs of `size` (mount's syntax: '4m') at `mount_point`, unmounted whatever happens."""
    mount_point = Path(mount_point)
    mount_point.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root")
    result = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mount_point)],
                            capture_output=True, text=True)
    if result.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {result.stderr.strip()}")
    try:
        yield mount_point
    finally:
        subprocess.run(["umount", "-l", str(mount_point)], check=False)


def free_bytes(path: Path) -> int:
    stats = os.statvfs(path)
    return stats.f_bavail * stats.f_frsize


def fill(mount_point: Path, leave: int = 0) -> Path:
    """Fill the file system with a filler file until a write fails with ENOSPC, then give `leave` bytes back
    (rounded up to whole pages). Returns the filler: delete it to free the space."""
    filler = Path(mount_point) / "filler"
    block = b"\xff" * (1 << 16)
    with open(filler, "ab", buffering=0) as handle:
        for size in (1 << 16, PAGE, 1):
            try:
                while True:
                    handle.write(block[:size])
            except OSError as error:
                assert error.errno == errno.ENOSPC, error
    assert free_bytes(mount_point) == 0
    if leave:
        os.truncate(filler, max(0, filler.stat().st_size - -(-leave // PAGE) * PAGE))
    return filler
