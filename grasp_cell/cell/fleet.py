"""`grasp_cell run --cells N`: a fleet, N cells feeding one learner over DDS, on one host or several.

Each cell is a grasp_sim_node and a heightmap_node under its own namespace (/cell_0, /cell_1, ...); the
learner is one policy_node with `cells` = N (msgs_doc/policy_node.md). Only heightmaps, outcomes and
commands cross between a cell and the learner; the raw camera frames stay inside the cell.

Roles:
- `all` (default): the N cells and the learner on this host, on a private DDS domain.
- `learner`: the learner alone, for N cells elsewhere on the same ROS_DOMAIN_ID.
- `cell`: cell K alone (`--cell-index K`), for a learner elsewhere.
The split roles default to ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET (an exported value, or ROS_STATIC_PEERS,
wins); see docs/fleet.md.

Leaves in runs/<name>/: attempts.csv (the learner's, with a `cell` column), metrics.csv (the whole fleet's), outcomes.csv
(every outcome of every cell, with a `cell` column), summary.json (attempts/s per cell and in total, the
learner's replay ratio and backlog, its memory and file descriptors over time), checkpoints/ and logs/.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from cell_contract import names
from cell_contract.dds import cell_environment, private_domain_id

from .launcher import CellProcesses, params_file_record, start_viewer
from .node_arguments import cell_remaps
from .monitor import OutcomeMonitor
from .process_usage import fd_count, rss_kb
from .run_directory import RunDirectory, executed_grasps, outcome_rows
from .supervise import (SPIN_S, Hook, Supervised, Watch, export_dds_environment, report_missing, supervise,
                        wait_for_publishers)
from .pauses import clock_offset, clock_steps, longest_silences

ROLES = ("all", "learner", "cell")
CELL_NODES = ("grasp_sim_node", "heightmap_node")
GRAPH_TIMEOUT_S = 60.0
SAMPLE_EVERY_S = 10.0  # the learner's memory and descriptors
KILL_WAIT_S = 20.0  # a due kill waits this long for its cell to be mid-primitive
# the monitor may hear a cell's last outcome before the learner has taken it in; a learner stopped then never
# records that attempt, so the runner waits (at most this long) for the learner's metrics to count it
LEARNER_CATCH_UP_S = 15.0


@dataclass
class FleetSpec:
    name: str
    attempts: int  # grasp attempts per cell
    cells: int
    role: str = "all"
    cell_index: int = 0
    out: Path = Path("runs")
    node_params: dict[str, dict] = field(default_factory=dict)  # grasp_sim_node, heightmap_node, policy_node
    params_file: str | None = None
    resume: bool = False
    domain_id: int | None = None
    kill_cell_every: int = 0  # > 0: SIGKILL one cell (in turn) every this many fleet attempts, restart it at once
    show_progress: bool = True
    view: bool = False  # role all: `grasp_cell view` of every cell beside the fleet (the recording in run_dir/view.rrd)
    camera_layout: str = "cell"  # every cell's (RunSpec.camera_layout)
    remaps: tuple[str, ...] = ()  # 'NODE:FROM:=TO' rules for every cell's nodes and the learner

    def node_remaps(self) -> dict[str, list[str]]:
        return cell_remaps(self.camera_layout, self.remaps, (*CELL_NODES, "policy_node"))

    @property
    def run_dir(self) -> Path:
        return Path(self.out) / self.name

    def namespaces(self) -> list[str]:
        return names.cell_namespaces(self.cells)


def fleet_environment(spec: FleetSpec) -> tuple[int, dict]:
    """(domain, environment) for the fleet's processes."""
    base = dict(os.environ)
    if spec.role == "all":
        domain = spec.domain_id if spec.domain_id is not None else private_domain_id()
    else:  # several hosts: one domain for all, discovery beyond localhost
        domain = spec.domain_id if spec.domain_id is not None else int(base.get("ROS_DOMAIN_ID", "0"))
        if "ROS_STATIC_PEERS" not in base:
            base.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    return domain, cell_environment(domain, base)


def cell_processes(spec: FleetSpec, index: int, domain: int, env: dict) -> CellProcesses:
    namespace = spec.namespaces()[index]
    params = {node: dict(spec.node_params.get(node, {})) for node in CELL_NODES}
    # cells differ: each its own scenes (seed + index)
    params["grasp_sim_node"]["seed"] = int(params["grasp_sim_node"].get("seed", 0)) + index
    if spec.camera_layout != "cell":
        params["grasp_sim_node"]["camera_layout"] = spec.camera_layout
    remaps = {node: rules for node, rules in spec.node_remaps().items() if node in CELL_NODES}
    return CellProcesses(domain, spec.run_dir / "logs" / names.cell_label(namespace), params, spec.params_file,
                         namespace=namespace, env=env, remaps=remaps)


def _yaml_sets(params_file: str | None, node: str, name: str) -> bool:
    """Whether a ROS parameter YAML gives `node` the parameter `name` (under any pattern that names it)."""
    if not params_file:
        return False
    import yaml

    document = yaml.safe_load(Path(params_file).read_text()) or {}
    return any(name in ((block or {}).get("ros__parameters") or {})
               for pattern, block in document.items() if pattern.rstrip("/").split("/")[-1] in (node, "**", "*"))


def learner_processes(spec: FleetSpec, domain: int, env: dict) -> CellProcesses:
    params = dict(spec.node_params.get("policy_node", {}))
    if spec.role == "all" and spec.cells > 1 and "threads" not in params and not _yaml_sets(spec.params_file, "policy_node", "threads"):
        # N cells share this host's cores with the learner: a decision on every core makes the sims of the
        # other cells wait (2 cells on 2 cores, quiet: 2.93 actions/s with decisions on 2 threads, 4.04 on 1;
        # one cell alone is faster on 2); the Q values do not depend on it
        params["threads"] = max(1, (os.cpu_count() or 1) // spec.cells)
    params.update(cells=spec.cells, max_attempts=spec.attempts, run_dir=str(spec.run_dir.resolve()),
                  resume=str(bool(spec.resume)).lower())
    remaps = {node: rules for node, rules in spec.node_remaps().items() if node == "policy_node"}
    return CellProcesses(domain, spec.run_dir / "logs", {"policy_node": params}, spec.params_file, env=env,
                         remaps=remaps)


def _resources(pid: int) -> dict:
    """Resident memory (MB) and open descriptors of a process (all its group's threads share them); {} once gone."""
    rss, fds = rss_kb(pid), fd_count(pid)
    return {} if rss is None or fds is None else {"rss_mb": round(rss / 1024, 1), "fds": fds}


class KillDrill(Hook):
    """The fault drill: SIGKILL one cell (in turn) every `every` fleet attempts, mid-primitive if one comes within
    KILL_WAIT_S, and restart it at once."""

    def __init__(self, every: int, cells: dict[int, CellProcesses], labels: dict[int, str], monitor: OutcomeMonitor,
                 total: int, restart) -> None:
        self.every, self.cells, self.labels, self.monitor, self.total = every, cells, labels, monitor, total
        self.restart = restart
        self.next_kill = every
        self.due_since: float | None = None
        self.kills: list[dict] = []

    def due(self) -> bool:
        # kills fall inside the run: one due at its last attempt would only restart a cell that is about to stop
        return bool(self.every and self.cells and self.next_kill < self.total and self.monitor.grasps >= self.next_kill)

    def pending(self) -> bool:
        return self.due()  # a kill that fell due still happens before the end (a busy cell, or any after KILL_WAIT_S)

    def spin(self, monitor: OutcomeMonitor) -> bool:
        if not self.due():
            return False
        # one callback at a time, so a cell's command is seen before its outcome clears it
        monitor.spin_until(SPIN_S, lambda: any(monitor.in_flight(self.labels[k]) for k in self.cells))
        return True

    def turn(self, elapsed_s: float) -> None:
        if not self.due():
            return
        if self.due_since is None:
            self.due_since = elapsed_s
        cells = list(self.cells)
        order = cells[len(self.kills) % len(cells):] + cells[:len(self.kills) % len(cells)]
        busy = [k for k in order if self.monitor.in_flight(self.labels[k])]
        if not busy and elapsed_s - self.due_since <= KILL_WAIT_S:
            return  # mid-primitive, if one comes in time
        victim = busy[0] if busy else order[0]
        self.due_since = None
        self.cells[victim].kill()
        self.monitor.forget_in_flight(self.labels[victim])
        self.restart(self.cells[victim])
        self.kills.append({"cell": self.labels[victim], "mid_primitive": bool(busy), "at_attempts": self.monitor.grasps,
                           "at_outcome": len(self.monitor.outcomes), "wall_s": round(elapsed_s, 1)})
        self.next_kill += self.every


class ResourceSampler(Hook):
    """The learner's memory and descriptors every SAMPLE_EVERY_S."""

    def __init__(self, learner: CellProcesses, monitor: OutcomeMonitor) -> None:
        self.learner, self.monitor = learner, monitor
        self.last_s = 0.0
        self.samples: list[dict] = []

    def turn(self, elapsed_s: float) -> None:
        if elapsed_s - self.last_s > SAMPLE_EVERY_S and self.learner.processes:
            self.last_s = elapsed_s
            usage = _resources(self.learner.processes["policy_node"].pid)
            if usage:
                self.samples.append({"wall_s": round(elapsed_s, 1), "attempts": self.monitor.grasps,
                                     "clock_offset_s": clock_offset(time.time(), time.monotonic()), **usage})


def _wait_for_learner(monitor: OutcomeMonitor, attempts: dict[str, int]) -> None:
    """Spin until the learner reports each cell's `attempts` in its metrics, or LEARNER_CATCH_UP_S passed (a cell
    stopped before its last s' came leaves that step to the learner's shutdown, which still records it)."""
    deadline = time.monotonic() + LEARNER_CATCH_UP_S
    while time.monotonic() < deadline and any(monitor.learner_attempts.get(label, 0) < count
                                              for label, count in attempts.items()):
        monitor.spin_for(0.2)


def _check(spec: FleetSpec) -> None:
    if spec.role not in ROLES:
        raise ValueError(f"role must be one of {ROLES}")
    if spec.cells < 1:
        raise SystemExit("--cells must be >= 1")
    if spec.role == "cell" and not 0 <= spec.cell_index < spec.cells:
        raise SystemExit(f"--cell-index must be in 0..{spec.cells - 1}")


def _fleet_watch(spec: FleetSpec, monitor: OutcomeMonitor, remaining: dict[str, int], learner) -> Watch:
    """A fleet counts each watched cell's grasps up to its share; any outcome is progress."""
    def stall_error(seconds: float) -> str:
        error = f"no outcome for {seconds:.0f} s; see {RunDirectory(spec.run_dir).logs}"
        return error + (f"\nlearner log:\n{learner.log_tail('policy_node')}" if learner is not None else "")

    return Watch(
        desc=spec.name, total=sum(remaining.values()), show_progress=spec.show_progress,
        done=lambda: sum(min(monitor.cell_grasps.get(label, 0), count) for label, count in remaining.items()),
        progress=lambda: len(monitor.outcomes),
        figures=lambda elapsed: dict(att_s=f"{monitor.grasps / elapsed:.2f}",
                                     **{label: f"{monitor.cell_grasps.get(label, 0) / elapsed:.2f}" for label in remaining}),
        # a split role waits for the other hosts as long as it takes; once attempts flow, a stall is an error
        stall_armed=lambda: bool(monitor.outcomes) or spec.role == "all", stall_error=stall_error,
        dead_error=lambda group, name: f"{name} ({group.namespace or 'learner'}) exited:\n{group.log_tail(name)}")


def run_fleet(spec: FleetSpec, stop: threading.Event | None = None) -> dict:
    """Run the spec's role until every cell it watches made spec.attempts grasp attempts."""
    _check(spec)
    namespaces = spec.namespaces()
    directory = RunDirectory(spec.run_dir)
    directory.claim(spec.resume or spec.role == "cell")  # a cell host adds its files beside the learner's
    domain, env = fleet_environment(spec)
    mine = [spec.cell_index] if spec.role == "cell" else list(range(spec.cells)) if spec.role == "all" else []
    watched = [namespaces[k] for k in mine] if spec.role == "cell" else namespaces
    cells = {k: cell_processes(spec, k, domain, env) for k in mine}
    learner = learner_processes(spec, domain, env) if spec.role in ("all", "learner") else None
    export_dds_environment(env)
    monitor = OutcomeMonitor(domain, namespaces=watched)
    viewer = (start_viewer(env, directory.logs, directory.path / "view.rrd", ("--namespaces", ",".join(namespaces)))
              if spec.view and spec.role == "all" else None)
    if viewer is not None and learner is not None:  # each cell's first decision waits for the viewer's Q-map reader
        learner.node_params["policy_node"].setdefault("q_map_listeners", 1)
    view = {}

    def stop_viewer() -> None:
        if viewer:
            view.update(path=str(directory.path / "view.rrd"), exit_code=viewer.stop())
    groups = list(cells.values()) + ([learner] if learner else [])
    node_pids: set[int] = set()

    def started(group: CellProcesses) -> None:
        group.start()
        node_pids.update(proc.pid for proc in group.processes.values())

    def launch() -> None:
        for group in cells.values():
            started(group)
        if cells:
            topics = [(monitor.node, names.absolute(names.OUTCOME, namespaces[k])) for k in mine]
            report_missing("grasp_cell run", wait_for_publishers(monitor, topics, groups, GRAPH_TIMEOUT_S),
                           GRAPH_TIMEOUT_S)
        if learner is not None:
            started(learner)

    labels = [names.cell_label(ns) for ns in watched]
    previous = directory.read_outcomes(missing_ok=True) if spec.resume and spec.role != "cell" else []
    # attempts is each cell's total: a resumed run goes on from the grasps its cells already made
    already = {label: len(executed_grasps(previous, cell=label)) for label in labels}
    remaining = {label: max(0, spec.attempts - already[label]) for label in labels}
    drill = KillDrill(spec.kill_cell_every, cells, {k: names.cell_label(namespaces[k]) for k in cells}, monitor,
                      sum(remaining.values()), started)
    hooks = [drill] + ([ResourceSampler(learner, monitor)] if learner is not None else [])
    settle = (lambda: _wait_for_learner(monitor, {label: already[label] + monitor.cell_grasps.get(label, 0)
                                                  for label in labels})) if learner is not None else None
    result = supervise(groups, monitor, _fleet_watch(spec, monitor, remaining, learner), launch, stop=stop,
                       hooks=hooks, settle=settle, teardown=stop_viewer, clock_after_launch=True)
    directory.write_outcomes(previous + _new_rows(spec, monitor, previous))
    summary = _fleet_summary(spec, monitor, result, labels, already)
    samples = hooks[1].samples if learner is not None else []
    summary.update(learner_resources=samples, wall_clock_steps=clock_steps(samples), cell_kills=drill.kills,
                   node_params=spec.node_params, camera_layout=spec.camera_layout, remaps=spec.node_remaps(),
                   params_file=params_file_record(spec.params_file),
                   node_pids=sorted(node_pids), domain_id=domain, exit_codes=result.exit_codes, error=result.error,
                   view=view or None)
    directory.write_summary(summary, "summary.json" if spec.role != "cell" else f"summary-{labels[0]}.json")
    return summary


def _new_rows(spec: FleetSpec, monitor: OutcomeMonitor, previous: list[dict]) -> list[dict]:
    """This leg's outcomes.csv rows, each with its cell."""
    rows = [{"cell": cell, **row} for cell, row in zip(monitor.cells, outcome_rows(monitor.outcomes))]
    if spec.role == "learner":
        # a learner host joins cells already running: its monitor first gets each cell's last few outcomes
        # (the outcome topic keeps them for late readers); the ones a resumed run already recorded go
        recorded = {tuple(sorted(row.items())) for row in previous}
        rows = [row for row in rows if tuple(sorted(row.items())) not in recorded]
    return rows


def _fleet_summary(spec: FleetSpec, monitor: OutcomeMonitor, result: Supervised, labels: list[str],
                   already: dict[str, int]) -> dict:
    wall = result.wall_s
    per_cell = {label: {"attempts": monitor.cell_grasps.get(label, 0), "before_resume": already[label],
                        "commands": monitor.cell_commands.get(label, 0),
                        "heightmap_frames": monitor.heightmap_frames.get(label),
                        "attempts_per_s": round(monitor.cell_grasps.get(label, 0) / wall, 3) if wall else None,
                        "longest_command_gaps": monitor.command_gaps.get(label, [])}
                for label in labels}
    return {
        "name": spec.name, "run_dir": str(spec.run_dir), "role": spec.role, "cells": spec.cells,
        "cell_index": spec.cell_index if spec.role == "cell" else None, "attempts": monitor.grasps,
        "successes": monitor.successes, "pushes": monitor.pushes, "wall_s": round(wall, 1),
        "attempts_per_s": round(monitor.grasps / wall, 3) if wall else None, "per_cell": per_cell,
        "learner": monitor.learner_stats(),
        "longest_silence": longest_silences(monitor.arrivals, monitor.cells,
                                            [o.executed and o.primitive == "grasp" for o in monitor.outcomes],
                                            result.started),
    }


def report(summary: dict) -> str:
    rate = summary["successes"] / summary["attempts"] if summary["attempts"] else None
    per_cell = ", ".join(f"{label} {v['attempts']} ({v['attempts_per_s']}/s)" for label, v in summary["per_cell"].items())
    lines = [f"{summary['attempts']} grasp attempts in {summary['wall_s']} s ({summary['attempts_per_s']} attempts/s"
             f" in total): {per_cell}" + (f"; {100 * rate:.0f} % lifted" if rate is not None else "")]
    learner = summary.get("learner") or {}
    if learner:
        lines.append("learner: " + ", ".join(f"{k} {v}" for k, v in sorted(learner.items())))
    if summary["cell_kills"]:
        lines.append(f"cells killed and restarted: {len(summary['cell_kills'])}")
    lines.append(f"in {summary['run_dir']}/")
    if summary["error"]:
        lines.append(f"error: {summary['error']}")
    return "\n".join(lines)
