"""Start the cell's nodes as processes on one private DDS domain, and stop them cleanly.

The pip-install counterpart of launch/grasp_cell.launch.py: same nodes, same YAML.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from cell_contract.dds import cell_environment, remove_dead_shm_segments
from cell_contract.processes import stop_process_group

from .node_arguments import ros_args, write_flags_file

NODE_MODULES = {
    "grasp_sim_node": "grasp_sim_node.node",
    "heightmap_node": "heightmap_node.node",
    "policy_node": "policy_node.node",
    "scripted_policy": "scripted_policy_node.node",  # the floors, in place of policy_node
    "cell_executor": "cell_executor.node",  # drives the cell through policy_node's service (--executor external)
}
POLICY_NODES = ("policy_node", "scripted_policy", "cell_executor")  # the nodes that send commands (and the policy)
# policy_node parameters of every frozen test: greedy, nothing learned or saved, and fp32 arithmetic, so that a
# network scores the same on every CPU (the node's precision 'auto' is bf16 where the CPU has native bf16)
FROZEN_POLICY_PARAMS = {"eval": "true", "checkpoint_every": 0, "precision": "fp32"}
REPO = Path(__file__).resolve().parents[2]


class CellProcesses:
    """The nodes named in `node_params` (name -> parameters), each a subprocess logging to
    `log_dir/<node>.log`, all under `namespace` ('' = the root: a single cell).

    `env`: the environment to start them in (default: `cell_environment(domain_id)`); `remaps`: node -> its
    'FROM:=TO' rules (`cell_remaps`). With a `params_file`, a node's own parameters win over it (`write_flags_file`:
    logs/<node>.flags.yaml)."""

    def __init__(self, domain_id: int, log_dir: Path, node_params: dict[str, dict], params_file: str | None = None,
                 namespace: str = "", env: dict | None = None, remaps: dict[str, list[str]] | None = None):
        self.domain_id = domain_id
        self.namespace = namespace
        self.log_dir = Path(log_dir)
        self.node_params = node_params
        self.params_file = params_file
        self.remaps = dict(remaps or {})
        self.nodes = tuple(node_params)  # the nodes to start: grasp_sim_node, heightmap_node, a policy (an executor)
        unknown = (set(self.nodes) | set(self.remaps)) - set(NODE_MODULES)
        if unknown:
            raise ValueError(f"unknown nodes {sorted(unknown)}; known: {sorted(NODE_MODULES)}")
        self.processes: dict[str, subprocess.Popen] = {}
        self.env = dict(env) if env is not None else cell_environment(domain_id)
        self.env["PYTHONPATH"] = str(REPO) + os.pathsep + self.env.get("PYTHONPATH", "")

    def start(self, only: tuple[str, ...] | None = None) -> CellProcesses:
        """Start the nodes (or those of them in `only`) that are not running yet."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        remove_dead_shm_segments()  # what nodes killed outright left in shared memory, here or in earlier cells
        for name in self.nodes:
            if name in self.processes or (only is not None and name not in only):
                continue
            params = self.node_params.get(name)
            flags = (write_flags_file(self.log_dir / f"{name}.flags.yaml", params, self.params_file)
                     if self.params_file and params else None)
            command = [sys.executable, "-m", NODE_MODULES[name],
                       *ros_args(params, self.params_file, self.namespace, self.remaps.get(name, ()), flags)]
            log = open(self.log_dir / f"{name}.log", "ab")
            self.processes[name] = subprocess.Popen(command, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                                    start_new_session=True)
            log.close()
        return self

    def kill(self) -> None:
        """SIGKILL every node at once (a cell lost mid-primitive), and forget them, so `start` restarts them."""
        for proc in self.processes.values():
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        for proc in self.processes.values():
            proc.wait()
        self.processes.clear()

    def dead(self) -> list[str]:
        return [name for name, proc in self.processes.items() if proc.poll() is not None]

    def log_tail(self, name: str, chars: int = 1500) -> str:
        path = self.log_dir / f"{name}.log"
        return path.read_text(errors="replace")[-chars:] if path.exists() else ""

    def stop(self, timeout: float = 20.0) -> dict[str, int]:
        """SIGINT everyone at once (the policy checkpoints on the way out), SIGKILL what lingers."""
        for proc in self.processes.values():
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
        deadline = time.monotonic() + timeout
        return {name: stop_process_group(proc, max(0.1, deadline - time.monotonic()), interrupt=False)
                for name, proc in self.processes.items()}

    def __enter__(self) -> CellProcesses:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def params_file_record(path: str | None) -> dict | None:
    """The --params file as the run read it (its path and text), so the run's summary alone reproduces it."""
    if not path:
        return None
    try:
        return {"path": str(path), "text": Path(path).read_text()}
    except OSError as error:
        return {"path": str(path), "text": None, "error": str(error)}


class ViewerProcess:
    """`grasp_cell view` beside a cell (`grasp_cell run --view`): its own process on the cell's domain, serving the
    web viewer and saving the recording to `save`; its output goes to `log_dir/viewer.log`."""

    ADDRESS_PREFIX = "web viewer at "

    def __init__(self, env: dict, log_dir: Path, save: Path, extra_args: tuple[str, ...] = ()) -> None:
        self.log_path = Path(log_dir) / "viewer.log"
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        env = dict(env)
        env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
        command = [sys.executable, "-m", "grasp_cell.cli", "view", "--web", "--save", str(save), *extra_args]
        with open(self.log_path, "ab") as log:
            self.process = subprocess.Popen(command, env=env, stdout=log, stderr=subprocess.STDOUT,
                                            start_new_session=True)

    def address(self, timeout: float = 60.0) -> str | None:
        """The web viewer's address once the viewer has printed it (None: it did not in `timeout` s, or it exited)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            text = self.log_path.read_text(errors="replace") if self.log_path.exists() else ""
            for line in text.splitlines():
                if self.ADDRESS_PREFIX in line:
                    return line.split(self.ADDRESS_PREFIX, 1)[1].strip()
            if self.process.poll() is not None:
                return None
            time.sleep(0.2)
        return None

    def stop(self, timeout: float = 20.0) -> int:
        """Ctrl-C (it flushes the recording and closes the file), SIGKILL if it lingers; the exit code."""
        return stop_process_group(self.process, timeout)


def start_viewer(env: dict, log_dir: Path, save: Path, extra_args: tuple[str, ...] = (),
                 command: str = "grasp_cell run") -> ViewerProcess | None:
    """A ViewerProcess once it serves (its address printed for the user, after `command`: the command it runs
    under); None, with the reason, if it exited (the `view` extra missing, say): the run goes on without it."""
    viewer = ViewerProcess(env, log_dir, save, extra_args)
    address = viewer.address()
    if address is not None:
        print(f"{command}: web viewer at {address}", file=sys.stderr, flush=True)
        return viewer
    if viewer.process.poll() is not None:
        tail = viewer.log_path.read_text(errors="replace")[-600:].strip()
        print(f"{command}: the viewer exited ({viewer.process.returncode}), running without it: {tail}",
              file=sys.stderr, flush=True)
        return None
    print(f"{command}: the viewer printed no address yet; see {viewer.log_path}", file=sys.stderr, flush=True)
    return viewer
