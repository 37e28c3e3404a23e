"""policy_node over real DDS against a fake cell: this process plays grasp_sim_node + heightmap_node.

The fake cell publishes 64 x 64 heightmaps with one raised blob, answers every command with an
outcome (grasp success = the grasp landed on the blob) and then the next heightmap pair, stamped after
the outcome, as the real cell does. It serves /grasp_cell/reset_scene, which is how the policy gets
a first frame when it starts after the sim.
"""

import csv
import json
import math
import signal
import threading
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import MapMetaData
from sensor_msgs.msg import Image
from std_srvs.srv import Trigger

from cell_contract import names
from cell_contract.geometry import quaternion_to_yaw
from cell_contract.grid import HeightmapGrid, Workspace
from cell_contract.images import numpy_to_image
from cell_contract.outcome import Outcome, to_status
from cell_contract.qos import stream_qos
from cell_contract.sim_time import to_time_msg
from node_process import node_process
from policy_node.agent import DQNAgent
from policy_node.replay import ReplayMemory
from ros_probe import RosProbe

RES = 0.007  # 64 x 64 cells over the default workspace: quick for the policy
GRID = HeightmapGrid(Workspace(), RES)


class FakeCell:
    def __init__(self, probe: RosProbe, drop_outcomes=(), seed: int = 0, grid: HeightmapGrid = GRID):
        self.probe, self.grid = probe, grid
        self.rng = np.random.default_rng(seed)
        self.sim_ns = 1_000_000_000
        self.drop_outcomes = set(drop_outcomes)  # command numbers whose outcome is "lost"
        self.commands = 0
        self.command_times, self.outcome_times = {}, {}  # command number -> time.monotonic() of its arrival / outcome
        self.after_outcome = None  # called with the command number once its outcome and s' are out
        self.attempts = 0
        self.grasp_yaws = []
        self.color_pub = probe.publisher(names.HEIGHTMAP_COLOR, Image)
        self.depth_pub = probe.publisher(names.HEIGHTMAP_DEPTH, Image)
        self.outcome_pub = probe.publisher(names.OUTCOME, DiagnosticArray)
        self.meta_pub = probe.publisher(names.HEIGHTMAP_METADATA, MapMetaData, latched=True)
        node = probe.node
        node.create_subscription(PoseStamped, names.GRASP_COMMAND, lambda m: self.on_command("grasp", m), stream_qos(20))
        node.create_subscription(PoseStamped, names.PUSH_COMMAND, lambda m: self.on_command("push", m), stream_qos(20))
        node.create_service(Trigger, names.RESET_SCENE_SERVICE, self.on_reset)
        self.resets = 0
        meta = MapMetaData(resolution=grid.resolution, width=grid.width, height=grid.height)
        ws = grid.workspace
        meta.origin.position.x, meta.origin.position.y, meta.origin.position.z = ws.x_min, ws.y_min, ws.z_min
        meta.origin.orientation.w = 1.0
        self.meta_pub.publish(meta)
        self.new_scene()

    def new_scene(self):
        r, c = self.rng.integers(12, self.grid.height - 12, 2)
        rr, cc = np.mgrid[0:self.grid.height, 0:self.grid.width]
        self.blob = (rr - r) ** 2 + (cc - c) ** 2 <= 36
        self.color = np.full(self.grid.shape + (3,), (120, 110, 100), np.uint8)
        self.color[self.blob] = (200, 50, 50)
        self.depth = np.full(self.grid.shape, 1e-4, np.float32)
        self.depth[self.blob] = 0.04

    def publish_state(self):
        stamp = to_time_msg(self.sim_ns * 1e-9)
        self.depth_pub.publish(numpy_to_image(self.depth, "32FC1", stamp, names.WORLD_FRAME))
        self.color_pub.publish(numpy_to_image(self.color, "rgb8", stamp, names.WORLD_FRAME))

    def on_reset(self, request, response):
        self.resets += 1
        self.sim_ns += 10_000_000
        self.new_scene()
        self.publish_state()
        response.success = True
        return response

    def on_command(self, primitive, msg):
        self.commands += 1
        self.command_times[self.commands] = time.monotonic()
        p, o = msg.pose.position, msg.pose.orientation
        yaw = quaternion_to_yaw(o.x, o.y, o.z, o.w)
        row, col = self.grid.cell_of(p.x, p.y)
        success = primitive == "grasp" and bool(self.grid.in_grid(row, col)) and bool(self.blob[row, col])
        if primitive == "grasp":
            self.attempts += 1
            self.grasp_yaws.append(yaw)
        self.sim_ns += 500_000_000
        outcome = Outcome(primitive, True, attempt=self.attempts, success=success, objects_remaining=1,
                          x=p.x, y=p.y, z=p.z, yaw=yaw, stamp_ns=self.sim_ns)
        if self.commands in self.drop_outcomes:
            return  # lost on the way: no outcome, no frame
        array = DiagnosticArray(status=[to_status(outcome)])
        array.header.stamp = to_time_msg(self.sim_ns * 1e-9)
        self.outcome_pub.publish(array)
        self.outcome_times[self.commands] = time.monotonic()
        if success:
            self.new_scene()  # the object was lifted: a new one appears
        self.publish_state()
        if self.after_outcome is not None:
            self.after_outcome(self.commands)


def read_csv(path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


POLICY_PARAMS = {"grasp_only": "true", "batch_size": 2, "lr": 0.001, "checkpoint_every": 4, "metrics_block": 4,
                 "request_frame_after": 0.5, "epsilon_decay_steps": 5.0, "seed": 1, "threads": 1, "learn_threads": 1}


def drive(probe, cell, attempts, timeout=150.0):
    assert probe.wait_for(lambda: cell.attempts >= attempts, timeout), f"only {cell.attempts} attempts"


def test_policy_runs_the_loop_writes_its_tables_and_resumes(tmp_path):
    run_dir = tmp_path / "run"
    probe = RosProbe("fake_cell")
    try:
        cell = FakeCell(probe)
        probe.subscribe(names.POLICY_METRICS, DiagnosticArray)
        params = dict(POLICY_PARAMS, run_dir=str(run_dir), max_attempts=8)
        with node_process("policy_node.node", params=params, log_path=tmp_path / "policy1.log") as process:
            drive(probe, cell, 8)
            probe.spin(1.0)
            assert cell.attempts == 8, "max_attempts stops the policy"
            assert process.poll() is None
        log = (tmp_path / "policy1.log").read_text()
        assert cell.resets >= 1, "the policy asked for a first frame"
        rows = read_csv(run_dir / "attempts.csv")
        assert [int(r["action"]) for r in rows] == list(range(1, 9))
        assert [int(r["attempt"]) for r in rows] == list(range(1, 9))
        assert all(r["primitive"] == "grasp" and r["executed"] == "1" for r in rows)
        for r in rows:  # the pose sent is the cell centre of the chosen pixel, yaw = rotation * pi / 8
            x, y = GRID.cell_center(int(r["row"]), int(r["col"]))
            assert float(r["x"]) == pytest.approx(float(x), abs=1e-6) and float(r["y"]) == pytest.approx(float(y), abs=1e-6)
            yaw = float(r["yaw"])
            assert math.isclose(math.remainder(yaw - int(r["rotation"]) * math.pi / 8, 2 * math.pi), 0.0, abs_tol=1e-4)
            assert r["loss"] != "" and int(r["replay_size"]) >= 1
        # the PoseStamped orientation carries that yaw (quaternion about +z)
        np.testing.assert_allclose([float(r["yaw"]) for r in rows], cell.grasp_yaws[:8], atol=1e-4)
        metrics = read_csv(run_dir / "metrics.csv")
        assert [m["ts"] for m in metrics] == ["4", "8"] and metrics[0]["algo"] == "DQN-tail"
        assert set(metrics[0]) == {"algo", "ts", "#episodes", "success"}
        assert (run_dir / "checkpoints" / "agent.pt").is_file()
        assert probe.messages[names.POLICY_METRICS], "metrics were published"
        values = {kv.key: kv.value for kv in probe.messages[names.POLICY_METRICS][-1].status[0].values}
        assert values["attempt"] == "8" and values["replay"] == "tail"
        assert "Traceback" not in log

        # resume: continues counting from the checkpoint, 4 more attempts
        params = dict(params, resume="true", max_attempts=12)
        with node_process("policy_node.node", params=params, log_path=tmp_path / "policy2.log"):
            drive(probe, cell, 12)
            probe.spin(1.0)
        rows = read_csv(run_dir / "attempts.csv")
        assert [int(r["attempt"]) for r in rows] == list(range(1, 13))
        assert [m["ts"] for m in read_csv(run_dir / "metrics.csv")] == ["4", "8", "12"]
        assert "loaded checkpoint" in (tmp_path / "policy2.log").read_text()
    finally:
        probe.close()


STOPPED_IN_A_CALLBACK = "stopped while a callback ran"


def stop_after_the_third_outcome(run_dir, log_path):
    """Run a policy against a fake cell with a 224 x 224 map and SIGINT it while it decides on the third outcome's
    s' (the rotated-input network: 16 trunk passes over the full map, hundreds of ms). The policy decides as soon
    as the outcome and s' are in (its learner thread trains meanwhile), so the stop goes half a decision after the
    cell has published them, a decision timed as the second outcome took to bring the third command.
    Returns the policy's log."""
    probe = RosProbe("fake_cell_stop")
    try:
        cell = FakeCell(probe, grid=HeightmapGrid(Workspace(), 0.002))
        params = dict(POLICY_PARAMS, run_dir=str(run_dir), checkpoint_every=0, epsilon_start=0.0, epsilon_end=0.0,
                      network="small")
        with node_process("policy_node.node", params=params, log_path=log_path) as process:
            stops = []

            def stop_in_the_third_decision(command: int) -> None:
                if command == 3 and not stops:
                    decision_s = cell.command_times[3] - cell.outcome_times[2]
                    stops.append(threading.Timer(0.5 * decision_s, process.send_signal, [signal.SIGINT]))
                    stops[0].start()

            cell.after_outcome = stop_in_the_third_decision
            drive(probe, cell, 3)
            assert probe.wait_for(lambda: process.poll() is not None, 60), "the policy did not stop"
    finally:
        probe.close()
    return log_path.read_text()


def test_a_stop_while_the_next_command_is_decided_keeps_the_step_just_completed(tmp_path):
    """rclpy's signal handler shuts the context down under the running callback, and the dispatch of the decision
    on s' then raises. The step the outcome completed is counted already: the final checkpoint must hold its
    experience and attempts.csv its row. A stop that misses the decision proves nothing, so it is tried again
    (up to 3 times) until one lands in it."""
    for attempt in range(3):
        run_dir = tmp_path / f"run{attempt}"
        log = stop_after_the_third_outcome(run_dir, tmp_path / f"policy{attempt}.log")
        checkpoint = DQNAgent.read_checkpoint(run_dir / "checkpoints")
        actions = json.loads(checkpoint["extra"])["actions"]
        memory = ReplayMemory.load(run_dir / "checkpoints" / checkpoint["replay"]["file"])
        rows = read_csv(run_dir / "attempts.csv")
        assert memory.total_added == actions == len(rows) >= 2, log[-2000:]
        assert "Traceback" not in log
        if STOPPED_IN_A_CALLBACK in log:
            return
    pytest.fail(f"none of 3 stops landed in a callback: the test proved nothing\n{log[-2000:]}")


def test_a_lost_outcome_is_detected_and_the_policy_resynchronises(tmp_path):
    run_dir = tmp_path / "run"
    probe = RosProbe("fake_cell_lossy")
    try:
        cell = FakeCell(probe, drop_outcomes={3})
        params = dict(POLICY_PARAMS, run_dir=str(run_dir), max_attempts=5, outcome_timeout=1.0)
        with node_process("policy_node.node", params=params, log_path=tmp_path / "policy.log"):
            drive(probe, cell, 6)  # 5 learned attempts + the lost one
            probe.spin(0.5)
        log = (tmp_path / "policy.log").read_text()
        assert "re-synchronising" in log
        rows = read_csv(run_dir / "attempts.csv")
        assert len(rows) == 5, "the lost command is not learned from"
    finally:
        probe.close()
