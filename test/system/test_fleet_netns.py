"""A fleet across hosts, for real: the learner and a cell in two network namespaces joined by a veth pair
(198.18.0.1/24 and 198.18.0.2/24, the benchmarking range), DDS discovering across it by multicast
(a multicast route on the veth, ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET) and carrying every message over UDP
(no shared memory between the "hosts"). Attempts flow from the cell, the learner learns them, and the
veth counters show the heightmaps crossed it. Each namespace holds only its loopback and its end of the
veth, so no traffic can leave for any other address. The namespaces are removed afterwards, also on failure."""

import csv
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from cell_contract.dds import private_domain_id

REPO = Path(__file__).resolve().parents[2]
LEARNER_ADDRESS, CELL_ADDRESS = "198.18.0.1/24", "198.18.0.2/24"  # RFC 2544 benchmarking range only
UDP_ONLY = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor><transport_id>udp_only</transport_id><type>UDPv4</type></transport_descriptor>
  </transport_descriptors>
  <participant profile_name="udp_only_participant" is_default_profile="true">
    <rtps><userTransports><transport_id>udp_only</transport_id></userTransports>
      <useBuiltinTransports>false</useBuiltinTransports></rtps>
  </participant>
</profiles>
"""
SMALL = {
    "/**": {"ros__parameters": {"resolution": 0.004}},
    "/**/grasp_sim_node": {"ros__parameters": {"camera_width": 160, "camera_height": 120, "num_objects": 4}},
    "/**/policy_node": {"ros__parameters": {"grasp_only": True}},
}
ATTEMPTS = 3


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=30)


class TwoHosts:
    """Two network namespaces and the veth pair between them; `close` removes everything."""

    def __init__(self) -> None:
        tag = f"{os.getpid() % 100000}"
        self.learner, self.cell = f"gcfleetL{tag}", f"gcfleetC{tag}"
        self.learner_if, self.cell_if = f"gcL{tag}", f"gcC{tag}"
        self.created: list[str] = []

    def open(self) -> "TwoHosts":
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
            ip("-n", namespace, "route", "add", "224.0.0.0/4", "dev", interface)  # DDS discovery's multicast
        return self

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


def _can_create_namespaces() -> str | None:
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


def test_a_learner_and_a_cell_in_two_network_namespaces(tmp_path):
    reason = _can_create_namespaces()
    if reason:
        pytest.skip(f"multi-host fleet test skipped: {reason}")
    profile = tmp_path / "udp_only.xml"
    profile.write_text(UDP_ONLY)
    params = tmp_path / "small.yaml"
    params.write_text(yaml.safe_dump(SMALL))
    env = dict(os.environ, ROS_DOMAIN_ID=str(private_domain_id()), ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET",
               FASTRTPS_DEFAULT_PROFILES_FILE=str(profile), PYTHONPATH=str(REPO))
    env.pop("ROS_STATIC_PEERS", None)
    common = ["--cells", "1", "--attempts", str(ATTEMPTS), "--params", str(params), "--name", "fleet", "--seed", "2"]
    hosts = TwoHosts()
    processes: list[subprocess.Popen] = []
    try:
        hosts.open()
        before = hosts.bytes_on(hosts.learner, hosts.learner_if)
        for namespace, role, out in ((hosts.learner, ["--role", "learner"], tmp_path / "learner_host"),
                                     (hosts.cell, ["--role", "cell", "--cell-index", "0"], tmp_path / "cell_host")):
            log = open(tmp_path / f"{out.name}.log", "w")
            processes.append(subprocess.Popen(
                ["ip", "netns", "exec", namespace, sys.executable, "-m", "grasp_cell.cli", "run", *role, *common,
                 "--out", str(out)], cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True))
            log.close()
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline and any(p.poll() is None for p in processes):
            time.sleep(1.0)
        logs = {name: (tmp_path / f"{name}.log").read_text()[-3000:] for name in ("learner_host", "cell_host")}
        assert all(p.poll() == 0 for p in processes), logs
        crossed = hosts.bytes_on(hosts.learner, hosts.learner_if) - before
    finally:
        for process in processes:
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGINT)
                try:
                    process.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    os.killpg(process.pid, signal.SIGKILL)
                    process.wait()
        hosts.close()
    listed = ip("netns", "list").stdout
    assert hosts.learner not in listed and hosts.cell not in listed

    with open(tmp_path / "learner_host" / "fleet" / "attempts.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    grasps = [r for r in rows if r["cell"] == "cell_0" and r["primitive"] == "grasp" and r["executed"] == "1"]
    assert len(grasps) >= ATTEMPTS
    assert any(r["loss"] not in ("", "nan") for r in rows)  # learnt, not only stored
    # the heightmaps (112 x 112 x 7 bytes a pair) reached the learner over the veth, not through shared memory
    assert crossed > ATTEMPTS * 112 * 112 * 7, crossed
