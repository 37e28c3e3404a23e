"""Stopping node subprocesses: Ctrl-C first (their shutdown path runs), SIGKILL if they linger."""

from __future__ import annotations

import os
import signal
import subprocess


def stop_process_group(process: subprocess.Popen, timeout: float = 10.0, interrupt: bool = True) -> int:
    """SIGINT the process group of `process` (started with start_new_session=True) unless
    `interrupt` is False (the caller already did), wait up to `timeout` seconds, then SIGKILL
    it; returns the exit code."""
    if process.poll() is None:
        try:
            if interrupt:
                os.killpg(process.pid, signal.SIGINT)
            process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
        except ProcessLookupError:
            process.wait()
    return process.returncode
