"""Sim time that jumps back: a real sim stopped the moment it answered a command and started again under the
same cell name (its clock starts again from 0, on another scene) while the policy holds a command decided on the
old sim's last heightmap, or still waits for that heightmap. Nothing is learnt across the jump: in every row of
attempts.csv the state, the outcome and s' are stamped in that order (a step mixing the two sims' episodes is
not: the new clock is behind the old one). Without the restart checks (an outcome stamped before its state, a
single cell's heightmap stamped before it) the new sim executes the old command on its own scene and that step
is learnt, or the restart goes unseen until a time-out."""

from __future__ import annotations

import os
import signal
import time

from diagnostic_msgs.msg import DiagnosticArray

from cell_contract import names
from ros_probe import RosProbe
from test_reliability_crash import GRID, POLICY, SMALL_SIM, attempts_csv, cell, read_text

# the restart checks' words: a new sim's first heightmap older than the command's state (the cell restarted), or
# the new sim ran the old command and its outcome came stamped before that state
RESTART_SEEN = ("the sim restarted", "the cell restarted", "outcome stamped before the state it was decided on")


def test_a_restarted_sims_clock_going_back_mixes_no_episodes(tmp_path):
    sim = dict(SMALL_SIM, seed=4, camera_rate=2.0)
    run_dir = tmp_path / "run"
    policy = dict(POLICY, **GRID, run_dir=str(run_dir), checkpoint_every=0)
    probe = RosProbe("clock_probe")
    probe.subscribe(names.OUTCOME, DiagnosticArray, depth=200)
    outcomes = probe.messages[names.OUTCOME]
    policy_log = tmp_path / "logs" / "policy_node.log"
    try:
        with cell(tmp_path / "logs", {"grasp_sim_node": sim, "heightmap_node": GRID, "policy_node": policy}) as nodes:
            assert probe.wait_for(lambda: len(outcomes) >= 3, 90), nodes.log_tail("policy_node")
            # stopped as a supervisor stops it, the moment it has answered: its subscription leaves at once, so
            # the policy holds the command it decides on the last heightmap (or still waits for that s')
            answered = len(outcomes)
            assert probe.wait_for(lambda: len(outcomes) > answered, 30), "no further outcome"
            old_sim = nodes.processes["grasp_sim_node"]
            os.killpg(old_sim.pid, signal.SIGINT)
            old_sim.wait(timeout=20)
            probe.spin(2.0)
            answered = len(outcomes)
            restarted_at = time.monotonic()
            with cell(tmp_path / "logs-sim2", {"grasp_sim_node": dict(sim, seed=5)}) as restarted:
                assert probe.wait_for(lambda: len(outcomes) >= answered + 3, 90), (
                    f"no outcomes from the new sim; policy: {nodes.log_tail('policy_node', 3000)}")
                recovered_s = time.monotonic() - restarted_at
                assert restarted.dead() == [] and nodes.dead() == ["grasp_sim_node"], nodes.log_tail("policy_node")
            text = read_text(policy_log)
            assert "Traceback" not in text
            seen = [line for line in text.splitlines() if any(s in line for s in RESTART_SEEN)]
            print(f"{len(outcomes) - answered} outcomes from the new sim, the third {recovered_s:.1f} s after its "
                  f"start; the restart seen as: {seen}")
        rows = attempts_csv(run_dir)
        assert len(rows) >= 5
        for row in rows:  # s, outcome, s' of one sim's life: stamped in order
            state, outcome = int(row["stamp_ns"]), int(row["outcome_stamp_ns"])
            assert state <= outcome, row
            if row["next_stamp_ns"]:
                assert outcome <= int(row["next_stamp_ns"]), row
        assert seen, ("the restart met no command in flight: the case went untested; "
                      f"{text[-3000:]}")
    finally:
        probe.close()
