"""The policy's run directory fills up mid-training (a real cell, run_dir on a small tmpfs that a filler file fills
once the first checkpoints are written): the policy stops cleanly with an error naming the disk's failure (exit
1), the last checkpoint and its replay memory load whole, attempts.csv has no torn row, and a policy restarted
with resume:=true once there is space goes on from that checkpoint."""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray

from cell_contract import names
from policy_node.agent import DQNAgent
from ros_probe import RosProbe
from small_disk import fill, small_disk
from test_reliability_crash import LOADED, POLICY, SO_FAR, attempts_csv, cell, last_attempt, read_text

CHECKPOINT_EVERY = 2


def test_a_full_run_directory_stops_the_policy_cleanly_and_it_resumes(tmp_path):
    with small_disk(tmp_path / "disk", "256m") as disk:
        run_dir = disk / "run"
        policy = dict(POLICY, run_dir=str(run_dir), checkpoint_every=CHECKPOINT_EVERY, metrics_block=CHECKPOINT_EVERY)
        probe = RosProbe("full_disk_probe")
        probe.subscribe(names.POLICY_METRICS, DiagnosticArray, depth=200)
        try:
            with cell(tmp_path / "logs", {"grasp_sim_node": {"seed": 3, "camera_rate": 1.0}, "heightmap_node": {},
                                          "policy_node": policy}) as nodes:
                assert probe.wait_for(lambda: last_attempt(probe) >= 2 * CHECKPOINT_EVERY + 1, 90), (
                    f"{last_attempt(probe)} attempts; {nodes.log_tail('policy_node')}")
                filler = fill(disk)
                policy_process = nodes.processes["policy_node"]
                assert probe.wait_for(lambda: policy_process.poll() is not None, 60), nodes.log_tail("policy_node")
                log = read_text(tmp_path / "logs" / "policy_node.log")
                assert policy_process.returncode == 1, log[-3000:]
                assert "cannot write the run directory" in log and "No space left on device" in log, log[-3000:]
                assert "Traceback" not in log, log[-3000:]
                assert not nodes.dead() or nodes.dead() == ["policy_node"], nodes.dead()

                # what the full disk left: a whole checkpoint, no temporary, no torn row
                checkpoint = DQNAgent.read_checkpoint(run_dir / "checkpoints")
                agent, extra = DQNAgent.load(run_dir / "checkpoints")
                saved_at = int(extra["attempts"])
                assert saved_at >= CHECKPOINT_EVERY and saved_at % CHECKPOINT_EVERY == 0, extra
                assert len(agent.memory) == int(checkpoint["replay"]["size"]) > 0
                leftovers = [p.name for p in run_dir.rglob("*") if ".tmp-" in p.name]
                assert not leftovers, leftovers
                rows = attempts_csv(run_dir)
                assert all(None not in r and None not in r.values() for r in rows), "a torn row"
                assert [int(r["action"]) for r in rows] == list(range(1, len(rows) + 1))
                print(f"disk filled: policy stopped at attempt {last_attempt(probe)} with {len(rows)} rows; "
                      f"last checkpoint at attempt {saved_at} ({len(agent.memory)} experiences)")

                filler.unlink()  # space again: resume
                before_resume = len(probe.messages[names.POLICY_METRICS])
                resumed_log = tmp_path / "logs-resumed" / "policy_node.log"
                with cell(tmp_path / "logs-resumed", {"policy_node": dict(policy, resume="true")}) as resumed:
                    assert probe.wait_for(lambda: SO_FAR.search(read_text(resumed_log)) is not None, 60), (
                        read_text(resumed_log)[-2000:])
                    _, step, experiences = LOADED.search(read_text(resumed_log)).groups()
                    assert int(step) == agent.steps and int(experiences) == len(agent.memory)
                    assert int(SO_FAR.search(read_text(resumed_log)).group(1)) == saved_at
                    target = saved_at + CHECKPOINT_EVERY + 1
                    assert probe.wait_for(lambda: len(probe.messages[names.POLICY_METRICS]) > before_resume
                                          and last_attempt(probe) >= target and resumed.dead() == [], 90), (
                        f"{last_attempt(probe)} attempts after resume; {resumed.log_tail('policy_node')}")
            # the resumed run cut attempts.csv back to the checkpoint and went on: no gap, no repeat
            rows = attempts_csv(run_dir)
            assert [int(r["action"]) for r in rows] == list(range(1, len(rows) + 1))
            grasps = [int(r["attempt"]) for r in rows if r["primitive"] == "grasp" and r["executed"] == "1"]
            assert grasps == list(range(1, len(grasps) + 1)) and grasps[-1] > saved_at
            assert int(DQNAgent.read_checkpoint(run_dir / "checkpoints")["replay"]["size"]) > len(agent.memory)
        finally:
            probe.close()
