"""`grasp_cell bench --soak`: a long run of the whole cell, watched from outside through /proc.

Runs `grasp_cell.cell.run.run_cell` (the three nodes as processes on a private DDS domain) for N grasp
attempts while a thread samples every node process every few seconds: resident memory (VmRSS in
/proc/<pid>/status) and open file descriptors (/proc/<pid>/fd). The policy's replay memory is kept
small (`replay_capacity`) so the run shows what matters for an overnight run: once the memory is full,
the policy's RSS stops growing. After the stop it checks that no node process (nor anything in its
process group) is left. The figures come back as a dict (JSON on stdout from the CLI, and
`soak.json` in the run directory):

    grasp_cell bench --soak [--soak-attempts 5000] [--soak-replay-capacity 1000]
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from pathlib import Path

from cell_contract.files import atomic_write_json

from grasp_cell.cell.launcher import NODE_MODULES
from grasp_cell.cell.run import RunSpec, run_cell
from grasp_cell.cell.process_usage import fd_count, read_proc, rss_kb
from grasp_cell.cell.run_directory import RunDirectory

SUPERVISOR = "supervisor"  # this process: grasp_cell run's monitor (outcome counting) lives here


def alive(pid: int) -> bool:
    """Running (not a zombie awaiting its parent)."""
    stat = read_proc(f"/proc/{pid}/stat")
    return stat is not None and stat[stat.rfind(")") + 2:].split()[0] not in ("Z", "X")


def group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
        return True
    except ProcessLookupError:
        return False
    except PermissionError:
        return True


def wait_until(predicate, timeout: float, interval: float = 0.1) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return bool(predicate())


def group_members(pgids) -> list[int]:
    """Live processes (any depth) whose process group is one of `pgids`."""
    pgids, members = set(pgids), []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            stat = read_proc(f"/proc/{entry}/stat")
            fields = stat[stat.rfind(")") + 2:].split() if stat else []
            if fields and int(fields[2]) in pgids and fields[0] not in ("Z", "X"):
                members.append(int(entry))
    return members


def node_children(parent: int | None = None) -> dict[str, int]:
    """The cell's node processes started by `parent` (default: this process), by node name."""
    parent = os.getpid() if parent is None else parent
    found: dict[str, int] = {}
    modules = {module: name for name, module in NODE_MODULES.items()}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        stat = read_proc(f"/proc/{entry}/stat")
        if stat is None or int(stat[stat.rfind(")") + 2:].split()[1]) != parent:
            continue
        argv = (read_proc(f"/proc/{entry}/cmdline") or "").split("\0")
        if "-m" in argv and argv.index("-m") + 1 < len(argv) and argv[argv.index("-m") + 1] in modules:
            found[modules[argv[argv.index("-m") + 1]]] = int(entry)
    return found


class ProcessSampler:
    """Samples RSS and fd counts of the node processes (and this one) every `interval` seconds."""

    def __init__(self, interval: float = 5.0) -> None:
        self.interval = interval
        self.samples: list[dict] = []  # {"t": unix time, "nodes": {name: {"pid", "rss_kb", "fds"}}}
        self.pids: dict[str, set[int]] = {}  # every pid seen per node (a restarted node would add one)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="soak-sampler", daemon=True)

    def sample(self) -> dict:
        nodes = {}
        for name, pid in dict(node_children(), **{SUPERVISOR: os.getpid()}).items():
            rss, fds = rss_kb(pid), fd_count(pid)
            if rss is None:
                continue
            nodes[name] = {"pid": pid, "rss_kb": rss, "fds": fds}
            if name != SUPERVISOR:
                self.pids.setdefault(name, set()).add(pid)
        record = {"t": time.time(), "nodes": nodes}
        self.samples.append(record)
        return record

    def _loop(self) -> None:
        while not self._stop.is_set():
            self.sample()
            self._stop.wait(self.interval)

    def start(self) -> ProcessSampler:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


def _attempts_by(rows: list[dict], t: float) -> int:
    """Grasp attempts the policy had learned from by Unix time t."""
    done = [int(r["attempt"]) for r in rows if float(r["wall_time"]) <= t]
    return max(done) if done else 0


def _mb(kb: int | None) -> float | None:
    return round(kb / 1024, 1) if kb is not None else None


def analyse(sampler: ProcessSampler, rows: list[dict], start: float, end: float, replay_capacity: int) -> dict:
    """Peak / timeline RSS, fd counts, when the replay memory filled and what RSS did afterwards."""
    samples = [s for s in sampler.samples if s["nodes"]]
    names = sorted({n for s in samples for n in s["nodes"]})
    # "start" = the first sample once the cell works (its first attempt): a node still importing has 3 fds
    working = float(rows[0]["wall_time"]) if rows else start
    per_node = {}
    for name in names:
        series = [(s["t"], s["nodes"][name]) for s in samples if name in s["nodes"]]
        rss = [v["rss_kb"] for _, v in series]
        fds = [v["fds"] for t, v in series if v["fds"] is not None and t >= working]
        timeline = {}
        for fraction in (0.25, 0.5, 0.75, 1.0):
            at = start + fraction * (end - start)
            before = [(t, v) for t, v in series if t <= at + 1e-6] or series[:1]
            t, v = before[-1]
            timeline[f"{int(fraction * 100)}%"] = {"rss_mb": _mb(v["rss_kb"]), "t_s": round(t - start, 1),
                                                   "attempts": _attempts_by(rows, t)}
        warm = [v["rss_kb"] for t, v in series if t >= working] or rss
        per_node[name] = {"peak_rss_mb": _mb(max(rss)), "rss_at_first_attempt_mb": _mb(warm[0]), "rss_mb_over_run": timeline,
                          "fds_start": fds[0] if fds else None, "fds_end": fds[-1] if fds else None,
                          "fds_max": max(fds) if fds else None, "samples": len(series)}

    replay = {"capacity": replay_capacity, "full_at_attempt": None, "full_at_s": None}
    full = next((r for r in rows if int(r["replay_size"] or 0) >= replay_capacity), None)
    if full is not None and "policy_node" in names:
        t_full = float(full["wall_time"])
        replay.update(full_at_attempt=int(full["attempt"]), full_at_s=round(t_full - start, 1))
        after = [(t, s["nodes"]["policy_node"]["rss_kb"]) for t, s in ((s["t"], s) for s in samples)
                 if t >= t_full and "policy_node" in s["nodes"]]
        if len(after) >= 2:
            attempts_after = max(1, _attempts_by(rows, after[-1][0]) - int(full["attempt"]))
            growth = after[-1][1] - after[0][1]
            replay.update(policy_rss_when_full_mb=_mb(after[0][1]), policy_rss_end_mb=_mb(after[-1][1]),
                          policy_rss_max_after_full_mb=_mb(max(v for _, v in after)),
                          policy_growth_after_full_mb=_mb(growth),
                          policy_growth_per_1000_attempts_after_full_mb=round(growth / 1024 / attempts_after * 1000, 2),
                          attempts_after_full=attempts_after)

    throughput = []  # attempts/s per quarter of the run: a backlog building up in DDS queues would slow it
    for q in range(4):
        t0, t1 = start + q * (end - start) / 4, start + (q + 1) * (end - start) / 4
        throughput.append(round((_attempts_by(rows, t1) - _attempts_by(rows, t0)) / max(t1 - t0, 1e-9), 3))
    return {"nodes": per_node, "replay": replay, "attempts_per_s_by_quarter": throughput}


def bench_figures(attempts: int = 5000, replay_capacity: int = 1000, sample_every_s: float = 5.0,
                  out: str | os.PathLike = "runs", name: str | None = None, seed: int = 0,
                  show_progress: bool | None = None, domain_id: int | None = None) -> dict:
    """Soak the whole cell for `attempts` grasp attempts; figures as a JSON-able dict (domain_id None: a
    private DDS domain, as `grasp_cell run` picks)."""
    name = name or f"soak-{time.strftime('%Y%m%d-%H%M%S')}"
    run_dir = Path(out) / name
    spec = RunSpec(name=name, attempts=attempts, out=Path(out), domain_id=domain_id, node_params={
        "grasp_sim_node": {"seed": seed, "camera_rate": 0.5},
        "heightmap_node": {},
        "policy_node": {"seed": seed, "run_dir": str(run_dir.resolve()), "replay_capacity": replay_capacity},
    })
    sampler = ProcessSampler(sample_every_s).start()
    start = time.time()
    try:
        summary = run_cell(spec, show_progress=sys.stderr.isatty() if show_progress is None else show_progress)
    finally:
        end = time.time()
        sampler.stop()
    # after run_cell's stop: nothing of the cell may be left running
    time.sleep(0.5)
    seen = {n: sorted(p) for n, p in sampler.pids.items()}
    still_running = {n: [p for p in pids if alive(p)] for n, pids in seen.items()}
    leaked = group_members(p for pids in seen.values() for p in pids)  # start_new_session: pgid = the node's pid
    for pid in leaked:  # reported, and not left behind
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    rows = RunDirectory(run_dir).read_attempts(missing_ok=True)
    last = rows[-1] if rows else {}
    figures = {
        "attempts": summary["attempts"], "wall_s": summary["wall_s"], "attempts_per_s": summary["attempts_per_s"],
        "success_rate": summary["success_rate"], "pushes": summary["pushes"], "rejected": summary["rejected"],
        "error": summary["error"], "exit_codes": summary["exit_codes"], "run_dir": str(run_dir),
        "sample_every_s": sample_every_s, "node_pids": seen,
        "node_pids_alive_after_stop": sum(len(v) for v in still_running.values()),
        "leaked_processes": len(leaked),  # anything left in the nodes' process groups (children included)
        "policy_counters_at_end": {k: last.get(k) for k in ("attempt", "replay_size", "epsilon")},
        **analyse(sampler, rows, start, end, replay_capacity),
        "reference": "bounded resources: RSS stops growing once the replay memory is full; no leaked processes or file handles",
    }
    figures["rss_timeline_file"] = str(run_dir / "soak.json")
    timeline = [{"t_s": round(s["t"] - start, 1), **{n: _mb(v["rss_kb"]) for n, v in s["nodes"].items()},
                 **{f"{n}_fds": v["fds"] for n, v in s["nodes"].items()}} for s in sampler.samples]
    atomic_write_json(run_dir / "soak.json", dict(figures, rss_timeline_mb=timeline), default=str)
    return figures
