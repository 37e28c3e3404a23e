"""`grasp_cell bench --soak` in miniature: the whole cell for a few attempts, every node sampled from /proc,
nothing left running afterwards. (The real soak, >= 5000 attempts, is a benchmark: docs/reliability.md.)"""

import json
import os
import signal
import subprocess
import sys

from grasp_cell.bench import soak


def test_proc_readers_follow_a_process_group_until_it_is_gone():
    leader = subprocess.Popen([sys.executable, "-c", "import subprocess, sys, time; "
                               "subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)']); time.sleep(60)"],
                              start_new_session=True)
    try:
        assert soak.wait_until(lambda: len(soak.group_members([leader.pid])) == 2, 20), "leader + grandchild"
        assert soak.alive(leader.pid) and soak.rss_kb(leader.pid) > 1000 and soak.fd_count(leader.pid) >= 3
    finally:
        os.killpg(leader.pid, signal.SIGKILL)
        leader.wait()
    assert not soak.alive(leader.pid) and soak.rss_kb(leader.pid) is None
    assert soak.wait_until(lambda: soak.group_members([leader.pid]) == [], 10)  # the grandchild too


def test_a_short_soak_reports_memory_fds_and_no_leaked_processes(tmp_path):
    figures = soak.bench_figures(attempts=4, replay_capacity=3, sample_every_s=0.5, out=tmp_path, name="soak",
                                 show_progress=False, domain_id=int(os.environ["ROS_DOMAIN_ID"]))
    assert figures["error"] is None and figures["attempts"] >= 4
    assert set(figures["node_pids"]) == {"grasp_sim_node", "heightmap_node", "policy_node"}
    assert figures["node_pids_alive_after_stop"] == 0 and figures["leaked_processes"] == 0
    for name in ("grasp_sim_node", "heightmap_node", "policy_node"):
        node = figures["nodes"][name]
        assert node["peak_rss_mb"] > 50 and node["fds_start"] > 3 and node["fds_end"] > 3
        assert set(node["rss_mb_over_run"]) == {"25%", "50%", "75%", "100%"}
    assert figures["replay"]["full_at_attempt"] is not None  # capacity 3 fills within 4 attempts
    saved = json.loads((tmp_path / "soak" / "soak.json").read_text())
    assert saved["rss_timeline_mb"] and saved["leaked_processes"] == 0
