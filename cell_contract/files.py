"""Atomic file writes: a reader (or a crash) sees the old file or the new one, never half of one.

Every file the cell writes for later use (checkpoints, replay memories, CSVs, summaries, plots)
goes through `atomic_write`: written to a temporary sibling, fsynced, renamed over the target, and
the rename made durable. A process killed mid-write leaves only a `.NAME.tmp-PID` sibling, which
`remove_stale_temporaries` clears once that process is gone.
"""

from __future__ import annotations

import csv
import io
import json
import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

_TEMPORARY = re.compile(r"^\..+\.tmp-(\d+)$")


def temporary_sibling(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


class _WriteErrorKeeper:
    """A binary file that remembers the OSError its write raised: torch.save turns a full disk into a RuntimeError
    ("unexpected pos ..."), and the writer's caller should see the disk's own error."""

    def __init__(self, handle: BinaryIO) -> None:
        self.handle, self.error = handle, None

    def write(self, data) -> int:
        try:
            return self.handle.write(data)
        except OSError as error:
            self.error = error
            raise

    def __getattr__(self, name):
        return getattr(self.handle, name)


def atomic_write(path: str | os.PathLike, write: Callable[[BinaryIO], None]) -> Path:
    """Call write(binary file) on a temporary sibling of `path`, fsync it, then rename it over `path`.

    A failed write (ENOSPC on a full disk) raises OSError naming `path` and leaves the old file and no temporary."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_sibling(path)
    try:
        with open(tmp, "wb") as handle:
            keeper = _WriteErrorKeeper(handle)
            try:
                write(keeper)
                handle.flush()
                os.fsync(handle.fileno())
            except Exception as error:
                cause = keeper.error or (error if isinstance(error, OSError) else None)
                if cause is None:
                    raise
                raise OSError(cause.errno, cause.strerror or str(cause), str(path)) from error
        os.replace(tmp, path)
    except OSError as error:
        if error.filename is None:  # e.g. the close that flushed the last bytes: name the file
            raise OSError(error.errno, error.strerror, str(path)) from error
        raise
    finally:
        if tmp.exists():
            tmp.unlink()
    try:  # make the rename itself durable
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write(path, lambda handle: handle.write(text.encode()))


def atomic_write_json(path: str | os.PathLike, data, **dump_options) -> Path:
    return atomic_write_text(path, json.dumps(data, indent=2, **dump_options) + "\n")


def atomic_write_csv(path: str | os.PathLike, fieldnames, rows) -> Path:
    """A CSV with a header row; `rows` are dicts (keys beyond `fieldnames` ignored) or sequences."""
    buffer = io.StringIO()
    rows = list(rows)
    if rows and isinstance(rows[0], dict):
        writer = csv.DictWriter(buffer, fieldnames=list(fieldnames), extrasaction="ignore", lineterminator="\n")
        writer.writeheader()
    else:
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(list(fieldnames))
    writer.writerows(rows)
    return atomic_write_text(path, buffer.getvalue())


def atomic_savefig(figure, path: str | os.PathLike, **savefig_options) -> Path:
    """A matplotlib figure saved atomically (the format follows the file name)."""
    fmt = Path(path).suffix.lstrip(".") or "png"
    return atomic_write(path, lambda handle: figure.savefig(handle, format=fmt, **savefig_options))


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temporaries(directory: str | os.PathLike) -> list[Path]:
    """Delete the temporaries that killed writers left in `directory` (not those of live processes)."""
    removed = []
    directory = Path(directory)
    if not directory.is_dir():
        return removed
    for entry in directory.iterdir():
        match = _TEMPORARY.match(entry.name)
        if match and entry.is_file() and not _pid_alive(int(match.group(1))):
            entry.unlink(missing_ok=True)
            removed.append(entry)
    return removed
