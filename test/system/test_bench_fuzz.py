"""`grasp_cell bench --fuzz N` in miniature: every node, real processes, 10 malformed messages per subscription
(the figures in docs/reliability.md come from N = 10 000; the CI's fuzz tests send 1000)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
MESSAGES = 10


def test_bench_fuzz_reports_every_node_with_its_footprint_and_no_crash():
    result = subprocess.run([sys.executable, "-m", "grasp_cell.cli", "bench", "--fuzz", str(MESSAGES)], cwd=REPO,
                            capture_output=True, text=True, timeout=600, start_new_session=True)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    report = json.loads(result.stdout)["fuzz"]
    assert report["messages_per_subscription"] == MESSAGES and report["crashes"] == 0
    assert set(report["nodes"]) == {"grasp_sim_node", "heightmap_node", "heightmap_node_pose_topic",
                                    "scripted_policy_heuristic", "scripted_policy_colour", "policy_node"}
    for name, node in report["nodes"].items():
        assert "error" not in node, (name, node)
        assert node["messages_sent"] == MESSAGES * len(node["subscriptions"]), (name, node)
        assert node["answering_after"] and node["exit_code"] == 0, (name, node)
        for when in ("before", "after"):
            assert node[when]["rss_kb"] > 10_000 and node[when]["fds"] > 3, (name, when, node[when])
        assert node["log_lines"]["traceback"] == 0, (name, node)
