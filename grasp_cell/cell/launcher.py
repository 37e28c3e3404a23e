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

from cell_contract import names
from cell_contract.dds import cell_environment, remove_dead_shm_segments
from cell_contract.files import atomic_write_text
from cell_contract.processes import stop_process_group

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


def ros_args(params: dict | None = None, params_file: str | None = None, namespace: str = "",
             remaps: list[str] | tuple[str, ...] = (), flags_file: Path | None = None) -> list[str]:
    """--ros-args for a node; under `namespace` every name of the cell moves there, the clock included. `remaps`:
    'FROM:=TO' rules. With `flags_file` (written by `write_flags_file`) the parameters come from it instead of -p."""
    args = ["--ros-args"]
    if namespace:
        args += ["-r", f"__ns:={names.namespace_of(namespace)}", *names.clock_remap(namespace)]
    for rule in remaps:
        args += ["-r", rule]
    if params_file:
        args += ["--params-file", str(params_file)]
    if flags_file is not None:
        return args + ["--params-file", str(flags_file)]
    for key, value in (params or {}).items():
        args += ["-p", f"{key}:={value}"]
    return args


def write_flags_file(path: Path, params: dict, params_file: str) -> Path:
    """`params` as a parameters file to pass after the user's `params_file`, so that they win over it.

    A `-p` flag loses to a node-specific section of a --params-file: -p rules join the '/**' section, which a
    node applies first, then every other section that matches it, in the order their patterns first appeared
    (measured with rclpy on Jazzy: test/nodes/test_launcher_params.py). A pattern first named in a later file comes
    last, so it must be one the user's file does not use; '/**/*' matches every node, and this file goes to one
    node's process only, as its -p flags would.
    """
    import yaml

    try:
        used = set(yaml.safe_load(Path(params_file).read_text()) or {})
    except (OSError, yaml.YAMLError, TypeError, ValueError):
        used = set()  # the node itself reports what is wrong with the file
    pattern = "/**/*"
    while pattern in used:
        pattern = "/**" + pattern
    values = {key: _as_flag_value(value) for key, value in params.items()}
    return atomic_write_text(path, yaml.safe_dump({pattern: {"ros__parameters": values}}, sort_keys=False))


def _as_flag_value(value):
    """The value `-p key:=value` would set: text is read as YAML, as rcl reads a -p rule's value."""
    import yaml

    if not isinstance(value, str):
        return value
    parsed = yaml.safe_load(value) if value else value
    return value if parsed is None else parsed


def parse_remap(rule: str, nodes) -> tuple[str, str]:
    """'NODE:FROM:=TO' (`grasp_cell run --remap`) -> (NODE, 'FROM:=TO'); ValueError saying what is wrong."""
    node, sep, remap = rule.partition(":")
    source, arrow, target = remap.partition(":=")
    if not sep or not arrow or not node or not source or not target or ":=" in target:
        raise ValueError(f"remap {rule!r} is not NODE:FROM:=TO (e.g. heightmap_node:camera/color/image_raw:=rgb)")
    if node not in nodes:
        raise ValueError(f"remap {rule!r}: no node {node!r} in this cell; its nodes: {', '.join(nodes)}")
    return node, remap


def cell_remaps(camera_layout: str, rules=(), nodes=tuple(NODE_MODULES)) -> dict[str, list[str]]:
    """Node -> its remap rules: heightmap_node's onto `camera_layout`'s camera topics (names.camera_remaps), then
    the user's 'NODE:FROM:=TO' `rules` (checked against `nodes`). Only nodes with a rule appear."""
    if camera_layout not in names.CAMERA_LAYOUTS:
        raise ValueError(f"camera layout {camera_layout!r} is none of {', '.join(names.CAMERA_LAYOUTS)}")
    remaps = {"heightmap_node": names.camera_remaps(camera_layout)[1::2]} if "heightmap_node" in nodes else {}
    for rule in rules:
        node, remap = parse_remap(rule, nodes)
        remaps.setdefault(node, []).append(remap)
    return {node: list(r) for node, r in remaps.items() if r}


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
