"""`grasp_cell bench --partition`: a learner and a cell on two "hosts" whose link goes down, then up.

The hosts are two network namespaces joined by a veth pair (198.18.0.1/24 and 198.18.0.2/24: the RFC 2544
benchmarking range, nothing routable), each holding only its loopback and its end of the veth, so no traffic
can leave for any other address; DDS discovers across the veth by multicast and carries every message over
UDP (a UDP-only Fast DDS profile: no shared memory between the "hosts"). `grasp_cell run --role learner` runs
in one, `--role cell` in the other. Once the learner has learnt `cut_after` attempts, the cell's end of the
veth goes down for `cut_s` seconds (a cable pulled: the learner's end loses its carrier), then up again.

Measured from the nodes' own log lines and the runners' summaries: when each side noticed (the DDS
liveliness lapse, cell_contract/liveliness.py), what became of the command in flight, when each side saw the
other back, how soon after the heal the cell was commanded again (the cell runner's longest gap between
commands), and the accounting: attempts the cell made, attempts the learner learnt, none twice.
Needs root and iproute2; the namespaces are removed afterwards, also on failure.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from cell_contract.dds import private_domain_id
from cell_contract.run_tables import ATTEMPTS_CSV, OUTCOMES_CSV, SUMMARY_JSON, read_document, read_table

REPO = Path(__file__).resolve().parents[2]
LEARNER_ADDRESS, CELL_ADDRESS = "198.18.0.1/24", "198.18.0.2/24"  # RFC 2544 benchmarking range only
MULTICAST = "224.0.0.0/4"  # DDS discovery's
UDP_ONLY = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor><transport_id>udp_only</transport_id><type>UDPv4</type></transport_descriptor>
  </transport_descriptors>
  <participant profile_name="udp_only_participant" is_default_profile="true">
    <rtps>{lease}<userTransports><transport_id>udp_only</transport_id></userTransports>
      <useBuiltinTransports>false</useBuiltinTransports></rtps>
  </participant>
</profiles>
"""
# small images and a coarse grid: the same code paths at a fraction of the machine time; primitives paced to
# wall time, so a command is in flight for seconds
SMALL = {
    "/**": {"ros__parameters": {"resolution": 0.004}},
    "/**/grasp_sim_node": {"ros__parameters": {"camera_width": 160, "camera_height": 120, "num_objects": 4,
                                               "real_time_factor": 1.0}},
    "/**/policy_node": {"ros__parameters": {"grasp_only": True}},
}
LOG_LINE = re.compile(r"\[(\d+\.\d+)\] \[[^\]]*\]: (.*)")


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=30)


class TwoHosts:
    """Two network namespaces and the veth pair between them; `close` removes everything."""

    def __init__(self) -> None:
        tag = f"{os.getpid() % 100000}"
        self.learner, self.cell = f"gcfleetL{tag}", f"gcfleetC{tag}"
        self.learner_if, self.cell_if = f"gcL{tag}", f"gcC{tag}"
        self.created: list[str] = []

    def open(self) -> TwoHosts:
        for namespace in (self.learner, self.cell):
            ip("netns", "add", namespace)
            self.created.append(namespace)
        ip("link", "add", self.learner_if, "type", "veth", "peer", "name", self.cell_if)
        for namespace, interface, address in ((self.learner, self.learner_if, LEARNER_ADDRESS),
                                              (self.cell, self.cell_if, CELL_ADDRESS)):
            ip("link", "set", interface, "netns", namespace)
            ip("-n", namespace, "link", "set", "lo", "up")
            ip("-n", namespace, "addr", "add", address, "dev", interface)
            ip("-n", namespace, "link", "set", interface, "up")
            ip("-n", namespace, "route", "add", MULTICAST, "dev", interface)
        return self

    def cut(self) -> float:
        """The cell's end of the link down: nothing crosses (traffic inside each namespace goes on)."""
        ip("-n", self.cell, "link", "set", self.cell_if, "down")
        return time.time()

    def heal(self) -> float:
        ip("-n", self.cell, "link", "set", self.cell_if, "up")
        ip("-n", self.cell, "route", "replace", MULTICAST, "dev", self.cell_if)  # a link set down loses it
        return time.time()

    def bytes_on(self, namespace: str, interface: str) -> int:
        total = 0
        for direction in ("rx_bytes", "tx_bytes"):
            result = subprocess.run(["ip", "netns", "exec", namespace, "cat",
                                     f"/sys/class/net/{interface}/statistics/{direction}"],
                                    capture_output=True, text=True, timeout=30)
            total += int(result.stdout.strip() or 0)
        return total

    def close(self) -> None:
        for namespace in self.created:  # deleting a namespace deletes its end of the veth, hence the pair
            ip("netns", "del", namespace, check=False)

    def gone(self) -> bool:
        listed = ip("netns", "list").stdout
        return self.learner not in listed and self.cell not in listed


def cannot_create_namespaces() -> str | None:
    """Why two network namespaces cannot be made here, or None."""
    if shutil.which("ip") is None:
        return "the `ip` tool (iproute2) is not installed"
    if os.geteuid() != 0:
        return "creating network namespaces needs root"
    probe = f"gcfleetprobe{os.getpid() % 100000}"
    result = ip("netns", "add", probe, check=False)
    if result.returncode != 0:
        return f"cannot create a network namespace here: {result.stderr.strip()}"
    ip("netns", "del", probe, check=False)
    return None


# Fast DDS's participant lease element; its announcement period stays well inside the lease (default: 3 s of 20 s)
PARTICIPANT_LEASE = ("<builtin><discovery_config><leaseDuration><sec>{lease}</sec></leaseDuration>"
                     "<leaseAnnouncement><sec>{announce}</sec></leaseAnnouncement></discovery_config></builtin>")


def two_host_environment(work: Path, participant_lease_s: int | None = None) -> dict:
    """The roles' environment: their own domain, discovery across the veth, UDP only. `participant_lease_s`: how
    long DDS keeps a silent participant (Fast DDS's default, 20 s, when None)."""
    profile = work / "udp_only.xml"
    lease = "" if participant_lease_s is None else PARTICIPANT_LEASE.format(
        lease=int(participant_lease_s), announce=max(1, int(participant_lease_s) // 6))
    profile.write_text(UDP_ONLY.format(lease=lease))
    env = dict(os.environ, ROS_DOMAIN_ID=str(private_domain_id()), ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET",
               FASTRTPS_DEFAULT_PROFILES_FILE=str(profile), PYTHONPATH=str(REPO))
    env.pop("ROS_STATIC_PEERS", None)
    return env


def start_roles(hosts: TwoHosts, work: Path, env: dict, attempts: int, params: Path, seed: int = 2) -> list:
    """`grasp_cell run --role learner` and `--role cell` in their namespaces, logging to work/<host>.log."""
    common = ["--cells", "1", "--attempts", str(attempts), "--params", str(params), "--name", "fleet",
              "--seed", str(seed)]
    processes = []
    for namespace, role, out in ((hosts.learner, ["--role", "learner"], work / "learner_host"),
                                 (hosts.cell, ["--role", "cell", "--cell-index", "0"], work / "cell_host")):
        log = open(work / f"{out.name}.log", "w")
        processes.append(subprocess.Popen(
            ["ip", "netns", "exec", namespace, sys.executable, "-m", "grasp_cell.cli", "run", *role, *common,
             "--out", str(out)], cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True))
        log.close()
    return processes


def stop_roles(processes) -> None:
    for process in processes:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGINT)
            try:
                process.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(process.pid, signal.SIGKILL)
                process.wait()


def _rows(path: Path) -> list[dict]:
    return read_table(path) if path.exists() else []


def log_lines(path: Path) -> list[tuple[float, str]]:
    """(wall time, text) of every ROS log line of a node's log."""
    text = path.read_text(errors="replace") if path.exists() else ""
    return [(float(m.group(1)), m.group(2)) for m in LOG_LINE.finditer(text)]


def _first(lines, text: str, after: float, before: float = float("inf")) -> tuple[float, str] | None:
    return next(((t, line) for t, line in lines if after <= t < before and text in line), None)


def partition_run(work: Path, cut_s: float, attempts: int = 10, cut_after: int = 3, timeout_s: float = 900.0,
                  camera_rate: float = 1.0, participant_lease_s: int | None = None) -> dict:
    """One learner + one cell, the link cut for `cut_s` s once `cut_after` attempts are learnt; the figures.

    `camera_rate`: the sim's idle frames per second (its default 1). Faster, an idle frame nearly always reaches
    the learner between its decision and the primitive, the state a command lost in the cut may predate.
    `participant_lease_s`: DDS's participant lease (default 20 s); a cut longer than it makes DDS drop the other
    side's endpoints, and with them the command in flight."""
    work.mkdir(parents=True, exist_ok=True)
    params = work / "small.yaml"
    node_params = yaml.safe_load(yaml.safe_dump(SMALL))
    node_params["/**/grasp_sim_node"]["ros__parameters"]["camera_rate"] = camera_rate
    params.write_text(yaml.safe_dump(node_params))
    env = two_host_environment(work, participant_lease_s)
    hosts = TwoHosts()
    processes: list = []
    learnt_csv = work / "learner_host" / "fleet" / ATTEMPTS_CSV
    cut = heal = None
    try:
        hosts.open()
        processes = start_roles(hosts, work, env, attempts, params)
        deadline = time.monotonic() + timeout_s
        learnt = 0
        while time.monotonic() < deadline and all(p.poll() is None for p in processes):
            rows = _rows(learnt_csv)
            if len(rows) > learnt:  # a step was just learnt: the next command went out before it
                learnt = len(rows)
                if learnt >= cut_after:
                    break
            time.sleep(0.05)
        if all(p.poll() is None for p in processes):
            cut = hosts.cut()
            time.sleep(cut_s)
            heal = hosts.heal()
        while time.monotonic() < deadline and any(p.poll() is None for p in processes):
            time.sleep(0.5)
    finally:
        stop_roles(processes)
        hosts.close()
    figures: dict = {"cut_s": cut_s, "attempts_per_role": attempts, "cut_after_learnt": cut_after,
                     "camera_rate": camera_rate,
                     "exit_codes": [p.returncode for p in processes], "namespaces_removed": hosts.gone(),
                     "cut_wall": cut, "heal_wall": heal}
    if cut is None:
        figures["error"] = "a role ended before the cut: " + " | ".join(
            (work / f"{name}.log").read_text(errors="replace")[-1500:] for name in ("learner_host", "cell_host"))
        return figures
    figures.update(_measure(work, cut, heal))
    return figures


def _measure(work: Path, cut: float, heal: float) -> dict:
    learner_log = log_lines(work / "learner_host" / "fleet" / "logs" / "policy_node.log")
    sim_log = log_lines(work / "cell_host" / "fleet" / "logs" / "cell_0" / "grasp_sim_node.log")
    out: dict = {}
    for name, lines, text, since in (
            ("learner_noticed_s", learner_log, "cell_0: grasp_sim_node: no DDS liveliness", cut),
            ("cell_noticed_s", sim_log, "policy_node: no DDS liveliness", cut),
            ("learner_saw_cell_back_s", learner_log, "cell_0: grasp_sim_node back after", heal),
            ("cell_saw_learner_back_s", sim_log, "policy_node back after", heal)):
        found = _first(lines, text, since)
        out[name] = round(found[0] - since, 2) if found else None
    # the command in flight at the cut: forgotten when DDS dropped the cell (its lease) or at outcome_timeout
    in_flight = [(t, line) for t, line in learner_log if cut <= t < heal + 5 and line.startswith("cell_0: ")
                 and ("its sim left" in line or "no outcome for" in line or "learning without s'" in line)]
    out["command_in_flight"] = ([{"after_cut_s": round(t - cut, 1), "log": line[:160]} for t, line in in_flight]
                                or "answered after the heal")
    cell_summary = work / "cell_host" / "fleet" / "summary-cell_0.json"
    learner_summary = work / "learner_host" / "fleet" / SUMMARY_JSON
    cell_side = read_document(cell_summary) if cell_summary.exists() else {}
    learner_side = read_document(learner_summary) if learner_summary.exists() else {}
    gaps = (cell_side.get("per_cell", {}).get("cell_0", {}) or {}).get("longest_command_gaps", [])
    spanning = [g for g in gaps if g["from_wall"] <= heal <= g["to_wall"] or cut <= g["from_wall"] <= heal]
    out["commanded_again_after_heal_s"] = round(spanning[0]["to_wall"] - heal, 2) if spanning else None
    out["longest_command_gap_s"] = gaps[0]["gap_s"] if gaps else None
    cell_outcomes = _rows(work / "cell_host" / "fleet" / OUTCOMES_CSV)
    made = [r for r in cell_outcomes if r["primitive"] == "grasp" and r["executed"] == "1"]
    learnt = [r for r in _rows(work / "learner_host" / "fleet" / ATTEMPTS_CSV)
              if r["cell"] == "cell_0" and r["primitive"] == "grasp" and r["executed"] == "1"]
    stamps = [r["outcome_stamp_ns"] for r in learnt]
    out.update({"attempts_made_by_cell": len(made), "attempts_learnt": len(learnt),
                "attempts_lost_to_learner": len(made) - len(learnt), "learnt_twice": len(stamps) - len(set(stamps)),
                "learner_heard_outcomes": learner_side.get("attempts"),
                "learner_error": learner_side.get("error"), "cell_error": cell_side.get("error"),
                "learner_exit_codes": learner_side.get("exit_codes"), "cell_exit_codes": cell_side.get("exit_codes")})
    return out


def bench_figures(cut_s: float = 120.0, attempts: int = 10) -> dict:
    reason = cannot_create_namespaces()
    if reason:
        return {"skipped": reason}
    with tempfile.TemporaryDirectory(prefix="grasp_cell_partition_") as work:
        return partition_run(Path(work), cut_s, attempts=attempts)
