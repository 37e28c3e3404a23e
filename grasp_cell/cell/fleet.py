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
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from cell_contract import names
from cell_contract.dds import cell_environment, private_domain_id
from cell_contract.files import atomic_write_csv, atomic_write_json

from .launcher import CellProcesses, params_file_record
from .monitor import OutcomeMonitor
from .pauses import clock_offset, clock_steps, longest_silences

ROLES = ("all", "learner", "cell")
CELL_NODES = ("grasp_sim_node", "heightmap_node")
GRAPH_TIMEOUT_S = 60.0
STALL_TIMEOUT_S = 180.0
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
    return CellProcesses(domain, spec.run_dir / "logs" / names.cell_label(namespace), params, spec.params_file,
                         namespace=namespace, env=env)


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
    return CellProcesses(domain, spec.run_dir / "logs", {"policy_node": params}, spec.params_file, env=env)


def _resources(pid: int) -> dict:
    """Resident memory (MB) and open descriptors of a process (all its group's threads share them)."""
    try:
        rss_kb = next(int(line.split()[1]) for line in open(f"/proc/{pid}/status") if line.startswith("VmRSS:"))
        return {"rss_mb": round(rss_kb / 1024, 1), "fds": len(os.listdir(f"/proc/{pid}/fd"))}
    except (OSError, StopIteration, ValueError):
        return {}


def _wait_for_outcome_publishers(monitor: OutcomeMonitor, namespaces, groups) -> None:
    deadline = time.monotonic() + GRAPH_TIMEOUT_S
    topics = [names.absolute(names.OUTCOME, ns) for ns in namespaces]
    while time.monotonic() < deadline:
        if all(monitor.node.count_publishers(topic) for topic in topics):
            return
        if any(group.dead() for group in groups):
            return
        monitor.spin_for(0.2)
    print(f"grasp_cell run: not every cell's outcome publisher seen after {GRAPH_TIMEOUT_S:.0f} s", file=sys.stderr)


def _wait_for_learner(monitor: OutcomeMonitor, attempts: dict[str, int]) -> None:
    """Spin until the learner reports each cell's `attempts` in its metrics, or LEARNER_CATCH_UP_S passed (a cell
    stopped before its last s' came leaves that step to the learner's shutdown, which still records it)."""
    deadline = time.monotonic() + LEARNER_CATCH_UP_S
    while time.monotonic() < deadline and any(monitor.learner_attempts.get(label, 0) < count
                                              for label, count in attempts.items()):
        monitor.spin_for(0.2)


def run_fleet(spec: FleetSpec, stop: threading.Event | None = None) -> dict:
    """Run the spec's role until every cell it watches made spec.attempts grasp attempts."""
    if spec.role not in ROLES:
        raise ValueError(f"role must be one of {ROLES}")
    if spec.cells < 1:
        raise SystemExit("--cells must be >= 1")
    namespaces = spec.namespaces()
    if spec.role == "cell" and not 0 <= spec.cell_index < spec.cells:
        raise SystemExit(f"--cell-index must be in 0..{spec.cells - 1}")
    run_dir = spec.run_dir
    if run_dir.exists() and not spec.resume and spec.role != "cell" and any(run_dir.iterdir()):
        raise SystemExit(f"{run_dir} exists; pass --resume to continue it or --name for a new run")
    run_dir.mkdir(parents=True, exist_ok=True)
    domain, env = fleet_environment(spec)
    mine = [spec.cell_index] if spec.role == "cell" else list(range(spec.cells)) if spec.role == "all" else []
    watched = [namespaces[k] for k in mine] if spec.role == "cell" else namespaces
    cells = {k: cell_processes(spec, k, domain, env) for k in mine}
    learner = learner_processes(spec, domain, env) if spec.role in ("all", "learner") else None
    os.environ.update({k: v for k, v in env.items() if k.startswith(("ROS_", "RMW_", "FASTRTPS"))})
    monitor = OutcomeMonitor(domain, namespaces=watched)
    groups = list(cells.values()) + ([learner] if learner else [])
    node_pids: set[int] = set()

    def started(group: CellProcesses) -> None:
        group.start()
        node_pids.update(proc.pid for proc in group.processes.values())

    for group in cells.values():
        started(group)
    if cells:
        _wait_for_outcome_publishers(monitor, [namespaces[k] for k in mine], groups)
    if learner is not None:
        started(learner)
    labels = [names.cell_label(ns) for ns in watched]
    previous = _read_rows(run_dir / "outcomes.csv") if spec.resume and spec.role != "cell" else []
    # attempts is each cell's total: a resumed run goes on from the grasps its cells already made
    already = {label: sum(1 for r in previous if r.get("cell") == label and r["primitive"] == "grasp"
                          and r["executed"] == "1") for label in labels}
    remaining = {label: max(0, spec.attempts - already[label]) for label in labels}
    total = sum(remaining.values())
    start = last_progress = last_sample = time.monotonic()
    samples, kills, error, heard, next_kill = [], [], None, 0, spec.kill_cell_every
    kill_due_since = None

    def kill_is_due() -> bool:
        # kills fall inside the run: one due at its last attempt would only restart a cell that is about to stop
        return bool(spec.kill_cell_every and cells and next_kill < total and monitor.grasps >= next_kill)

    try:
        with tqdm(total=total, unit="grasp", desc=spec.name, dynamic_ncols=True, disable=not spec.show_progress) as bar:
            # a kill that fell due still happens before the end (a busy cell, or any after KILL_WAIT_S)
            while any(monitor.cell_grasps.get(label, 0) < remaining[label] for label in labels) or kill_is_due():
                if stop is not None and stop.is_set():
                    error = "interrupted"
                    break
                if kill_is_due():  # look after every callback, so a cell's command is seen before its outcome clears it
                    monitor.spin_until(0.2, lambda: any(monitor.in_flight(names.cell_label(namespaces[k]))
                                                        for k in cells))
                else:
                    monitor.spin_for(0.2)
                now = time.monotonic()
                if len(monitor.outcomes) > heard:
                    heard, last_progress = len(monitor.outcomes), now
                    done = sum(min(monitor.cell_grasps.get(label, 0), remaining[label]) for label in labels)
                    bar.update(done - bar.n)
                    elapsed = max(now - start, 1e-9)
                    rates = {label: f"{monitor.cell_grasps.get(label, 0) / elapsed:.2f}" for label in labels}
                    bar.set_postfix(att_s=f"{monitor.grasps / elapsed:.2f}", **rates)
                due = kill_is_due()
                if due and kill_due_since is None:
                    kill_due_since = now
                if due:
                    order = list(cells)[len(kills) % len(cells):] + list(cells)[:len(kills) % len(cells)]
                    busy = [k for k in order if monitor.in_flight(names.cell_label(namespaces[k]))]
                    if busy or now - kill_due_since > KILL_WAIT_S:  # mid-primitive, if one comes in time
                        victim = busy[0] if busy else order[0]
                        label = names.cell_label(namespaces[victim])
                        kill_due_since = None
                        cells[victim].kill()
                        monitor.forget_in_flight(label)
                        started(cells[victim])
                        kills.append({"cell": label, "mid_primitive": bool(busy), "at_attempts": monitor.grasps,
                                      "at_outcome": len(monitor.outcomes), "wall_s": round(now - start, 1)})
                        next_kill += spec.kill_cell_every
                if learner is not None and now - last_sample > SAMPLE_EVERY_S and learner.processes:
                    last_sample = now
                    usage = _resources(learner.processes["policy_node"].pid)
                    if usage:
                        samples.append({"wall_s": round(now - start, 1), "attempts": monitor.grasps,
                                        "clock_offset_s": clock_offset(time.time(), time.monotonic()), **usage})
                dead = [(group, name) for group in groups for name in group.dead()]
                if dead:
                    group, name = dead[0]
                    error = f"{name} ({group.namespace or 'learner'}) exited:\n{group.log_tail(name)}"
                    break
                # a split role waits for the other hosts as long as it takes; once attempts flow, a stall is an error
                if (heard or spec.role == "all") and now - last_progress > STALL_TIMEOUT_S:
                    error = f"no outcome for {STALL_TIMEOUT_S:.0f} s; see {run_dir / 'logs'}"
                    if learner is not None:
                        error += f"\nlearner log:\n{learner.log_tail('policy_node')}"
                    break
        if error is None and learner is not None:
            _wait_for_learner(monitor, {label: already[label] + monitor.cell_grasps.get(label, 0) for label in labels})
    except KeyboardInterrupt:
        error = "interrupted"
    finally:
        wall = time.monotonic() - start
        exit_codes = {}
        for group in groups:
            for node, code in group.stop().items():
                exit_codes[f"{group.namespace}/{node}" if group.namespace else node] = code
        monitor.spin_for(0.5)
        monitor.close()

    rows = [{"cell": cell, **row} for cell, row in zip(monitor.cells, _outcome_rows(monitor.outcomes))]
    if spec.role == "learner":
        # a learner host joins cells already running: its monitor first gets each cell's last few outcomes
        # (the outcome topic keeps them for late readers); the ones a resumed run already recorded go
        recorded = {tuple(sorted(row.items())) for row in previous}
        rows = [row for row in rows if tuple(sorted(row.items())) not in recorded]
    if rows or previous:
        all_rows = previous + rows
        atomic_write_csv(run_dir / "outcomes.csv", list(all_rows[0]), all_rows)
    per_cell = {label: {"attempts": monitor.cell_grasps.get(label, 0), "before_resume": already[label],
                        "commands": monitor.cell_commands.get(label, 0),
                        "heightmap_frames": monitor.heightmap_frames.get(label),
                        "attempts_per_s": round(monitor.cell_grasps.get(label, 0) / wall, 3) if wall else None}
                for label in labels}
    summary = {
        "name": spec.name, "run_dir": str(run_dir), "role": spec.role, "cells": spec.cells,
        "cell_index": spec.cell_index if spec.role == "cell" else None, "attempts": monitor.grasps,
        "successes": monitor.successes, "pushes": monitor.pushes, "wall_s": round(wall, 1),
        "attempts_per_s": round(monitor.grasps / wall, 3) if wall else None, "per_cell": per_cell,
        "learner": monitor.learner_stats(), "learner_resources": samples, "cell_kills": kills,
        "longest_silence": longest_silences(monitor.arrivals, monitor.cells,
                                            [o.executed and o.primitive == "grasp" for o in monitor.outcomes], start),
        "wall_clock_steps": clock_steps(samples),
        "node_params": spec.node_params, "params_file": params_file_record(spec.params_file), "node_pids": sorted(node_pids),
        "domain_id": domain, "exit_codes": exit_codes, "error": error,
    }
    atomic_write_json(run_dir / ("summary.json" if spec.role != "cell" else f"summary-{labels[0]}.json"), summary,
                      default=str)
    return summary


def _outcome_rows(outcomes) -> list[dict]:
    from .run import outcome_rows  # one format for outcomes.csv, single cell or fleet

    return outcome_rows(outcomes)


def _read_rows(path: Path) -> list[dict]:
    from .run import read_outcomes_csv

    return read_outcomes_csv(path) if path.exists() else []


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
