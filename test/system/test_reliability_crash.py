"""Crash-resume without loss, with the real nodes as processes (grasp_cell.cell.launcher.CellProcesses).

(a) kill -9 policy_node during training (checkpoint_every 5), restart it with resume:=true on the same
    run_dir: it continues from the last checkpoint with its attempt counter (lost attempts <=
    checkpoint_every, stated and measured below), its optimizer state (Adam's step counts continue) and
    its replay memory (the old experiences are still there, unchanged), and it keeps training.
(b) kill -9 grasp_sim_node in the middle of a primitive (real_time_factor 1, so a primitive takes
    seconds of wall time; camera_rate 0, so no idle frame rescues the policy): the policy notices
    through outcome_timeout, keeps running and resumes commanding when a new sim process starts.
(c) kill -9 in the middle of a checkpoint write (in a subprocess that patches the writer to write half
    a file and then SIGKILL itself, at three points of DQNAgent.save): the previous checkpoint still
    loads, whole; and an ordinary write failure (disk full) leaves it too.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import torch
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped

from cell_contract import names
from cell_contract.qos import stream_qos
from grasp_cell.cell.launcher import CellProcesses
from policy_node.agent import AgentConfig, DQNAgent, Transition
from policy_node.replay import ReplayMemory
from policy_node.state import Observation
from ros_probe import RosProbe

REPO = Path(__file__).resolve().parents[2]
CHECKPOINT_EVERY = 5
LOADED = re.compile(r"loaded checkpoint (\S+) \(step (\d+), (\d+) experiences\)")
SO_FAR = re.compile(r"(\d+) attempts so far")
POLICY = {"threads": 1, "learn_threads": 1, "seed": 2, "request_frame_after": 1.0}
# small images and a coarse grid (112 x 112 heightmaps) make each attempt cheap: neither the checkpoint, the
# replay memory and the counters in (a) nor the timeout and the restart in (b) depend on the image size
GRID = {"resolution": 0.004}
SMALL_SIM = {"camera_width": 160, "camera_height": 120, "num_objects": 4}


@contextmanager
def cell(log_dir: Path, node_params: dict):
    """Nodes as processes in this test's DDS domain; whatever happens, every process group is gone after."""
    processes = CellProcesses(int(os.environ["ROS_DOMAIN_ID"]), log_dir, node_params)
    try:
        yield processes.start()
    finally:
        processes.stop(timeout=15)
        for proc in processes.processes.values():  # the launcher waits for the leaders; reap the groups too
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def kill9(processes: CellProcesses, name: str) -> None:
    proc = processes.processes[name]
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL


def metrics_values(msg: DiagnosticArray) -> dict[str, str]:
    return {kv.key: kv.value for kv in msg.status[0].values}


def last_attempt(probe: RosProbe) -> int:
    metrics = probe.messages[names.POLICY_METRICS]
    return int(metrics_values(metrics[-1])["attempt"]) if metrics else 0


def read_text(path: Path) -> str:
    return path.read_text(errors="replace") if path.exists() else ""


def attempts_csv(run_dir: Path) -> list[dict]:
    import csv

    with open(run_dir / "attempts.csv", newline="") as handle:
        return list(csv.DictReader(handle))


def adam_steps(payload: dict) -> list[int]:
    return [int(s["step"]) for _, s in sorted(payload["optimizer"]["state"].items())]


# --- (a) -----------------------------------------------------------------------------------------------

def test_kill9_policy_then_resume_loses_at_most_checkpoint_every_attempts(tmp_path):
    run_dir = tmp_path / "run"
    policy = dict(POLICY, **GRID, run_dir=str(run_dir), checkpoint_every=CHECKPOINT_EVERY,
                  metrics_block=CHECKPOINT_EVERY)
    probe = RosProbe("crash_probe_policy")
    probe.subscribe(names.POLICY_METRICS, DiagnosticArray, depth=200)
    probe.subscribe(names.OUTCOME, DiagnosticArray, depth=200)
    try:
        with cell(tmp_path / "logs", {"grasp_sim_node": dict(SMALL_SIM, seed=3, camera_rate=1.0),
                                      "heightmap_node": GRID, "policy_node": policy}) as nodes:
            # train until a checkpoint exists and the counter is between two checkpoints (so attempts are lost)
            assert probe.wait_for(lambda: last_attempt(probe) >= 2 * CHECKPOINT_EVERY + 2
                                  and last_attempt(probe) % CHECKPOINT_EVERY not in (0, CHECKPOINT_EVERY - 1), 70), (
                f"{last_attempt(probe)} attempts; {nodes.log_tail('policy_node')}")
            kill9(nodes, "policy_node")
            probe.spin(1.0)  # take what the dead policy had published before the kill
            killed_at = max(int(r["attempt"]) for r in attempts_csv(run_dir))  # flushed per row
            saved = tmp_path / "checkpoint-at-kill"
            shutil.copytree(run_dir / "checkpoints", saved)  # the checkpoint the restart will find
            old = DQNAgent.read_checkpoint(saved)
            old_extra = json.loads(old["extra"])
            resumed_from = int(old_extra["attempts"])
            lost = killed_at - resumed_from
            print(f"killed at attempt {killed_at}; last checkpoint at attempt {resumed_from}: {lost} attempts lost")
            # the bound: checkpoints are written at every multiple of checkpoint_every, so at most the attempts
            # since the last multiple are lost: 0 <= lost <= checkpoint_every (= 5 here; < 5 unless the kill
            # lands inside the write of a checkpoint, which then leaves the previous one)
            assert resumed_from % CHECKPOINT_EVERY == 0 and resumed_from >= CHECKPOINT_EVERY
            assert 0 <= lost <= CHECKPOINT_EVERY
            assert adam_steps(old) and min(adam_steps(old)) > 0, "the checkpoint carries Adam's state"

            outcomes_before = len(probe.messages[names.OUTCOME])
            with cell(tmp_path / "logs-resumed", {"policy_node": dict(policy, resume="true")}) as resumed:
                log = tmp_path / "logs-resumed" / "policy_node.log"
                assert probe.wait_for(lambda: SO_FAR.search(read_text(log)) is not None, 40), read_text(log)[-2000:]
                _, step, experiences = LOADED.search(read_text(log)).groups()
                assert int(step) == int(old["counters"]["steps"])
                assert int(experiences) == int(old["replay"]["size"]) > 0
                assert int(SO_FAR.search(read_text(log)).group(1)) == resumed_from
                # training continues: new outcomes, the counter goes on from the checkpoint, past the next one
                target = resumed_from + CHECKPOINT_EVERY + 1
                assert probe.wait_for(lambda: last_attempt(probe) >= target
                                      and len(probe.messages[names.OUTCOME]) > outcomes_before, 60), (
                    f"{last_attempt(probe)} attempts after resume; {resumed.log_tail('policy_node')}")
                assert resumed.dead() == [], resumed.log_tail("policy_node")
            assert "Traceback" not in read_text(log)

        # after a clean stop: the final checkpoint continues the old one in every respect
        new = DQNAgent.read_checkpoint(run_dir / "checkpoints")
        new_extra = json.loads(new["extra"])
        assert new_extra["attempts"] > resumed_from + CHECKPOINT_EVERY
        total = lambda p: int(p["counters"]["updates"]) + int(p["counters"]["replay_updates"])  # noqa: E731
        # Adam's per-parameter step counts went on from the checkpoint's (a fresh optimizer would restart at 0)
        assert [n - o for n, o in zip(adam_steps(new), adam_steps(old))] == [total(new) - total(old)] * len(adam_steps(old))
        # the replay memory kept every old experience unchanged and added the new ones after them
        old_memory = ReplayMemory.load(saved / old["replay"]["file"])
        new_memory = ReplayMemory.load(run_dir / "checkpoints" / new["replay"]["file"])
        n = len(old_memory)
        assert new_memory.total_added == old_memory.total_added + (new_extra["actions"] - old_extra["actions"])
        for column in ("primitive", "rotation", "row", "col", "reward", "step"):
            np.testing.assert_array_equal(new_memory.column(column)[:n], old_memory.column(column))
        # attempts.csv was cut back to the checkpoint and continued: one row per action, no gap, no repeat
        rows = attempts_csv(run_dir)
        assert [int(r["action"]) for r in rows] == list(range(1, len(rows) + 1))
        grasps = [int(r["attempt"]) for r in rows if r["primitive"] == "grasp" and r["executed"] == "1"]
        assert grasps == list(range(1, len(grasps) + 1))
        first_resumed = rows[int(old_extra["actions"])]  # the first action of the resumed process
        assert resumed_from <= int(first_resumed["attempt"]) <= resumed_from + 1
        assert float(first_resumed["wall_time"]) > float(rows[int(old_extra["actions"]) - 1]["wall_time"])
    finally:
        probe.close()


# --- (b) -----------------------------------------------------------------------------------------------

def test_kill9_sim_mid_primitive_policy_times_out_and_resumes_with_a_new_sim(tmp_path):
    sim = dict(SMALL_SIM, seed=4, camera_rate=0.0, real_time_factor=1.0)
    policy = dict(POLICY, **GRID, run_dir=str(tmp_path / "run"), outcome_timeout=3.0, checkpoint_every=0)
    probe = RosProbe("crash_probe_sim")
    commands: list[float] = []
    for topic in (names.GRASP_COMMAND, names.PUSH_COMMAND):
        probe.node.create_subscription(PoseStamped, topic, lambda m: commands.append(time.monotonic()), stream_qos(200))
    probe.subscribe(names.OUTCOME, DiagnosticArray, depth=200)
    outcomes = probe.messages[names.OUTCOME]
    try:
        with cell(tmp_path / "logs", {"grasp_sim_node": sim, "heightmap_node": GRID, "policy_node": policy}) as nodes:
            assert probe.wait_for(lambda: len(outcomes) >= 2, 70), nodes.log_tail("policy_node")
            sent = len(commands)
            assert probe.wait_for(lambda: len(commands) > sent, 30), "no further command"
            answered = len(outcomes)
            kill9(nodes, "grasp_sim_node")  # a few ms after the command: the arm is moving (>= 1.5 s per primitive)
            killed = time.monotonic()
            policy_log = tmp_path / "logs" / "policy_node.log"
            assert probe.wait_for(lambda: "re-synchronising" in read_text(policy_log), 15), read_text(policy_log)[-2000:]
            noticed = time.monotonic() - killed
            assert len(outcomes) == answered, "the sim was killed mid-primitive: that command was never answered"
            probe.spin(3.0)  # the policy waits: no sim, no frames
            assert nodes.dead() == ["grasp_sim_node"], nodes.log_tail("policy_node")
            waiting_commands = len(commands)

            with cell(tmp_path / "logs-sim2", {"grasp_sim_node": dict(sim, seed=5)}) as restarted:
                assert probe.wait_for(lambda: len(outcomes) >= answered + 2, 60), (
                    f"no outcomes from the new sim; policy: {nodes.log_tail('policy_node')}")
                assert len(commands) > waiting_commands
                assert restarted.dead() == [] and nodes.dead() == ["grasp_sim_node"]
            text = read_text(policy_log)
            assert "Traceback" not in text
            print(f"timeout noticed {noticed:.1f} s after the kill; {len(outcomes) - answered} outcomes from the new sim")
    finally:
        probe.close()


# --- (c) -----------------------------------------------------------------------------------------------

KILL_DURING_SAVE = r"""
import io, os, signal, sys
from pathlib import Path
import numpy as np, torch
sys.path[:0] = [sys.argv[3], str(Path(sys.argv[3]).parent)]  # this module, and the tiers' helpers it imports
from test_reliability_crash import agent_with_steps
where, directory = sys.argv[1], Path(sys.argv[2])
agent = agent_with_steps(0, 3)
agent.save(directory, extra={"attempts": 3})
agent_with_steps(3, 6, agent)  # more training, then a checkpoint that dies half-way

def savez_half_then_kill(f, *args, **kwargs):
    buffer = io.BytesIO()
    real_savez(buffer, *args, **kwargs)
    die_after(f, buffer.getvalue())

def save_half_then_kill(obj, f, *args, **kwargs):
    buffer = io.BytesIO()
    real_save(obj, buffer, *args, **kwargs)
    die_after(f, buffer.getvalue())

def die_after(f, data):
    f.write(data[: len(data) // 2])
    f.flush()
    os.fsync(f.fileno())
    os.kill(os.getpid(), signal.SIGKILL)

real_savez, real_save = np.savez, torch.save
if where == "replay":  # inside the replay file's write
    np.savez = savez_half_then_kill
elif where == "between":  # the new replay file is complete, agent.pt not yet started
    torch.save = lambda *a, **k: os.kill(os.getpid(), signal.SIGKILL)
elif where == "agent":  # inside agent.pt's write
    torch.save = save_half_then_kill
agent.save(directory, extra={"attempts": 6})
print("not killed")
"""


def observation(i: int) -> Observation:
    rng = np.random.default_rng(i)
    color = rng.integers(0, 255, (48, 48, 3), dtype=np.uint8)
    depth = np.zeros((48, 48), np.float32)
    r, c = rng.integers(8, 40, 2)
    depth[r - 4:r + 4, c - 4:c + 4] = 0.04
    return Observation(color, depth, stamp_ns=i)


def agent_with_steps(start: int, stop: int, agent: DQNAgent | None = None) -> DQNAgent:
    torch.set_num_threads(1)
    agent = agent or DQNAgent(AgentConfig(seed=1, batch_size=2, threads=1, learn_threads=1, lr=1e-3))
    for i in range(start, stop):
        state = observation(i)
        decision = agent.decide(state)
        agent.learn(Transition(state, decision, 1.0, True, observation(i + 1), 0.0, False))
    return agent


@pytest.mark.parametrize("where", ["replay", "between", "agent"])
def test_kill9_during_a_checkpoint_write_leaves_the_previous_checkpoint(tmp_path, where):
    directory = tmp_path / "checkpoints"
    result = subprocess.run([sys.executable, "-c", KILL_DURING_SAVE, where, str(directory), str(Path(__file__).parent)],
                            cwd=REPO, capture_output=True, text=True, timeout=120, start_new_session=True)
    assert result.returncode == -signal.SIGKILL, result.stdout + result.stderr[-3000:]
    leftovers = sorted(p.name for p in directory.iterdir())
    if where in ("replay", "agent"):  # the kill really hit a half-written file
        assert any(".tmp-" in name for name in leftovers), leftovers
    if where == "between":  # a complete new replay file that no agent.pt names yet
        assert len([n for n in leftovers if n.startswith("replay-")]) == 2, leftovers
    agent, extra = DQNAgent.load(directory)
    assert extra == {"attempts": 3} and agent.steps == 3 and agent.updates == 3
    assert len(agent.memory) == 3 and agent.memory.total_added == 3
    assert agent.optimizer.state_dict()["state"], "optimizer state restored"
    # and life goes on: the next checkpoint is written and read normally, the stale replay file is removed
    agent_with_steps(3, 4, agent)
    agent.save(directory, extra={"attempts": 4})
    again, extra = DQNAgent.load(directory)
    assert extra == {"attempts": 4} and again.steps == 4 and len(again.memory) == 4
    assert len(list(directory.glob("replay-*.npz"))) == 1
    assert not [p for p in directory.iterdir() if ".tmp-" in p.name], "the killed writer's temporary is cleared"


def test_a_failing_checkpoint_write_leaves_the_previous_checkpoint(tmp_path, monkeypatch):
    directory = tmp_path / "checkpoints"
    agent = agent_with_steps(0, 2)
    agent.save(directory, extra={"attempts": 2})
    before = {p.name: p.read_bytes() for p in directory.iterdir()}
    agent_with_steps(2, 4, agent)
    real = torch.save

    def disk_full(obj, f, *args, **kwargs):
        real(obj, f, *args, **kwargs)
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(torch, "save", disk_full)
    with pytest.raises(OSError):
        agent.save(directory, extra={"attempts": 4})
    monkeypatch.setattr(torch, "save", real)
    assert not [p for p in directory.iterdir() if ".tmp-" in p.name], "the temporary file is removed"
    assert (directory / "agent.pt").read_bytes() == before["agent.pt"]
    back, extra = DQNAgent.load(directory)
    assert extra == {"attempts": 2} and back.steps == 2 and len(back.memory) == 2
