"""A fleet across hosts, for real: the learner and a cell in two network namespaces joined by a veth pair
(198.18.0.1/24 and 198.18.0.2/24, the benchmarking range; grasp_cell/bench/partition.py's TwoHosts), DDS discovering across it by multicast
(a multicast route on the veth, ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET) and carrying every message over UDP
(no shared memory between the "hosts"). Attempts flow from the cell, the learner learns them, and the
veth counters show the heightmaps crossed it. Each namespace holds only its loopback and its end of the
veth, so no traffic can leave for any other address. The namespaces are removed afterwards, also on failure."""

import csv
import subprocess
import time

import pytest
import yaml

from grasp_cell.bench.partition import TwoHosts, cannot_create_namespaces, start_roles, stop_roles, two_host_environment

SMALL = {
    "/**": {"ros__parameters": {"resolution": 0.004}},
    "/**/grasp_sim_node": {"ros__parameters": {"camera_width": 160, "camera_height": 120, "num_objects": 4}},
    "/**/policy_node": {"ros__parameters": {"grasp_only": True}},
}
ATTEMPTS = 3


def test_a_learner_and_a_cell_in_two_network_namespaces(tmp_path):
    reason = cannot_create_namespaces()
    if reason:
        pytest.skip(f"multi-host fleet test skipped: {reason}")
    params = tmp_path / "small.yaml"
    params.write_text(yaml.safe_dump(SMALL))
    env = two_host_environment(tmp_path)
    hosts = TwoHosts()
    processes: list[subprocess.Popen] = []
    try:
        hosts.open()
        before = hosts.bytes_on(hosts.learner, hosts.learner_if)
        processes = start_roles(hosts, tmp_path, env, ATTEMPTS, params)
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline and any(p.poll() is None for p in processes):
            time.sleep(1.0)
        logs = {name: (tmp_path / f"{name}.log").read_text()[-3000:] for name in ("learner_host", "cell_host")}
        assert all(p.poll() == 0 for p in processes), logs
        crossed = hosts.bytes_on(hosts.learner, hosts.learner_if) - before
    finally:
        stop_roles(processes)
        hosts.close()
    assert hosts.gone()

    with open(tmp_path / "learner_host" / "fleet" / "attempts.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    grasps = [r for r in rows if r["cell"] == "cell_0" and r["primitive"] == "grasp" and r["executed"] == "1"]
    assert len(grasps) >= ATTEMPTS
    assert any(r["loss"] not in ("", "nan") for r in rows)  # learnt, not only stored
    # the heightmaps (112 x 112 x 7 bytes a pair) reached the learner over the veth, not through shared memory
    assert crossed > ATTEMPTS * 112 * 112 * 7, crossed
