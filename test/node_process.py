"""Start cell nodes as real subprocesses for tests, and always clean them up."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

from cell_contract.processes import stop_process_group

REPO = Path(__file__).resolve().parents[1]


@contextmanager
def node_process(module: str, *args: str, params: dict | None = None, log_path: Path | None = None,
                 namespace: str = "", env_extra: dict | None = None):
    """Run `python -m <module> [args] --ros-args [-r __ns:=namespace] -p k:=v ...` in this test's DDS domain."""
    command = [sys.executable, "-m", module, *args]
    if params or namespace:
        command += ["--ros-args"]
        if namespace:
            command += ["-r", f"__ns:={namespace}"]
        for key, value in (params or {}).items():
            command += ["-p", f"{key}:={value}"]
    env = dict(os.environ, **(env_extra or {}))
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    out = open(log_path, "w") if log_path else subprocess.DEVNULL
    process = subprocess.Popen(command, cwd=REPO, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        yield process
    finally:
        stop_process_group(process)
        if log_path:
            out.close()


def wait_for(predicate, timeout: float, interval: float = 0.05, spin=None) -> bool:
    """Poll predicate (spinning `spin()` between polls) until true or timeout."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if spin is not None:
            spin()
        if predicate():
            return True
        if spin is None:
            time.sleep(interval)
    return predicate()
