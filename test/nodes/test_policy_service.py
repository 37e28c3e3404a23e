"""policy_node's service over real DDS: /policy/get_action_candidates answered by a frozen and by a learning policy,
a served candidate's typed outcome learnt like the node's own steps, bad requests refused with their reason, and
1000 requests from 4 concurrent clients all answered with the node's memory flat.

This process plays the cell's other side: it publishes the heightmaps (what heightmap_node would) and, as an
external executor, the typed outcomes of the candidates it chose (what the sim or a real cell's executor would).
"""

import csv
import math
import threading
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from grasp_cell_interfaces.msg import ActionOutcome
from grasp_cell_interfaces.srv import GetActionCandidates
from nav_msgs.msg import MapMetaData
from sensor_msgs.msg import Image

from cell_contract import names
from cell_contract.geometry import quaternion_to_yaw
from cell_contract.grid import HeightmapGrid, Workspace
from cell_contract.images import numpy_to_image
from cell_contract.messages import grid_to_metadata
from cell_contract.outcome import Outcome, to_action_outcome, to_status
from cell_contract.sim_time import to_nanoseconds, to_time_msg
from node_process import node_process
from policy_node.agent import DQNAgent
from policy_node.serving import rank
from policy_node.state import Observation
from heightmap_scenes import one_block
from ros_probe import RosProbe

SERVICE = "/" + names.GET_ACTION_CANDIDATES
SMALL_GRID = HeightmapGrid(Workspace(), 0.014)  # 32 x 32: a fresh narrow network ranks it in tens of ms
MODEL_GRID = HeightmapGrid(Workspace(), 0.007)  # 64 x 64 for the shipped network
FAST = {"threads": 1, "learn_threads": 1, "request_frame_after": 0.0}




class Executor:
    """The test's side of the cell: heightmaps out, service calls, typed outcomes out."""

    def __init__(self, probe: RosProbe, grid: HeightmapGrid):
        self.probe, self.grid = probe, grid
        self.color_pub = probe.publisher(names.HEIGHTMAP_COLOR, Image)
        self.depth_pub = probe.publisher(names.HEIGHTMAP_DEPTH, Image)
        probe.publisher(names.HEIGHTMAP_METADATA, MapMetaData, latched=True).publish(grid_to_metadata(grid))
        self.outcome_pub = probe.publisher(names.ACTION_OUTCOME, ActionOutcome)
        self.diagnostic_pub = probe.publisher(names.OUTCOME, DiagnosticArray)
        self.client = probe.node.create_client(GetActionCandidates, SERVICE)

    def ready(self, timeout=90.0):
        assert self.probe.wait_for(self.client.service_is_ready, timeout), "no service"
        for publisher in (self.color_pub, self.depth_pub, self.outcome_pub):
            assert self.probe.wait_for_subscribers(publisher, timeout)

    def publish_state(self, color, depth, stamp_ns):
        stamp = to_time_msg(stamp_ns * 1e-9)
        self.depth_pub.publish(numpy_to_image(depth, "32FC1", stamp, names.WORLD_FRAME))
        self.color_pub.publish(numpy_to_image(color, "rgb8", stamp, names.WORLD_FRAME))

    def call(self, request=None, timeout=60.0, **fields):
        request = request or GetActionCandidates.Request()
        for key, value in fields.items():
            setattr(request, key, value)
        future = self.client.call_async(request)
        assert self.probe.wait_for(future.done, timeout), "the service did not answer"
        return future.result()

    def latest(self, timeout=60.0, **fields):
        """The first successful answer on the latest state (the node may not have the heightmaps yet)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            response = self.call(**fields)
            if response.success:
                return response
            assert "no heightmap yet" in response.message, response.message
            self.probe.spin(0.2)
        raise AssertionError("no answer on the latest state")

    def report(self, candidate, stamp_ns, diagnostic_too=False, **fields):
        """Publish the typed outcome of executing `candidate`, settled at `stamp_ns`."""
        p = candidate.pose.pose.position
        o = candidate.pose.pose.orientation
        outcome = Outcome(candidate.primitive, True, x=p.x, y=p.y, z=p.z, yaw=quaternion_to_yaw(o.x, o.y, o.z, o.w),
                          stamp_ns=stamp_ns, **fields)
        self.outcome_pub.publish(to_action_outcome(outcome, to_nanoseconds(candidate.pose.header.stamp)))
        if diagnostic_too:  # as the sim publishes it: both forms
            array = DiagnosticArray(status=[to_status(outcome)])
            array.header.stamp = to_time_msg(stamp_ns * 1e-9)
            self.diagnostic_pub.publish(array)


def sent_state(grid, color, depth, stamp_ns, metadata=True):
    request = GetActionCandidates.Request()
    stamp = to_time_msg(stamp_ns * 1e-9)
    request.color = numpy_to_image(color, "rgb8", stamp, names.WORLD_FRAME)
    request.depth = numpy_to_image(depth, "32FC1", stamp, names.WORLD_FRAME)
    if metadata:
        request.metadata = grid_to_metadata(grid)
    return request


def read_rows(path):
    if not path.is_file():
        return []
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def check_candidate_geometry(candidate, grid, state_stamp):
    x, y = grid.cell_center(candidate.row, candidate.col)
    pose = candidate.pose
    assert pose.header.frame_id == names.WORLD_FRAME and pose.header.stamp == state_stamp
    assert (pose.pose.position.x, pose.pose.position.y) == pytest.approx((float(x), float(y)), abs=1e-6)
    o = pose.pose.orientation
    assert o.x == 0.0 and o.y == 0.0  # a yaw about +z alone
    yaw = candidate.rotation * 2 * math.pi / candidate.num_rotations
    assert math.isclose(math.remainder(quaternion_to_yaw(o.x, o.y, o.z, o.w) - yaw, 2 * math.pi), 0.0, abs_tol=1e-5)


def test_a_frozen_policy_answers_as_its_network_ranks(tmp_path):
    """The shipped network, frozen: the latest state and a sent one, ranked as the pure core ranks them here."""
    log = tmp_path / "policy.log"
    probe = RosProbe("service_frozen")
    params = dict(FAST, init_checkpoint="default", eval="true", drive_cell="false", run_dir=str(tmp_path / "run"),
                  resolution=MODEL_GRID.resolution)
    try:
        executor = Executor(probe, MODEL_GRID)
        with node_process("policy_node.node", params=params, log_path=log) as process:
            executor.ready()
            refused = executor.call()
            assert not refused.success and "no heightmap yet" in refused.message
            color, depth = one_block(MODEL_GRID, (20, 30), 6)
            executor.publish_state(color, depth, 5_000_000_000)
            response = executor.latest(top_k=4)
            assert to_nanoseconds(response.state_stamp) == 5_000_000_000
            assert "models/default/policy.pt sha256:" in response.model and "updates" not in response.model
            assert len(response.candidates) == 4 and response.decision_ms > 0
            qs = [c.q_value for c in response.candidates]
            assert qs == sorted(qs, reverse=True) and not any(c.explored for c in response.candidates)
            for candidate in response.candidates:
                check_candidate_geometry(candidate, MODEL_GRID, response.state_stamp)
            # distinct actions: no two of one primitive within avoid_radius_cells (4) of each other
            cells = [(c.primitive, c.row, c.col) for c in response.candidates]
            for i, (p, r, c) in enumerate(cells):
                assert all(p != q or max(abs(r - s), abs(c - t)) > 4 for q, s, t in cells[:i])

            # the same state ranked here by the pure core: the same actions
            agent, _ = DQNAgent.load("models/default", eval_mode=True)
            here = rank(agent, Observation(color, depth, stamp_ns=5_000_000_000), MODEL_GRID, ("grasp", "push"), 4)
            assert [(c.decision.primitive, c.decision.rotation, c.decision.row, c.decision.col)
                    for c in here.candidates] == [(c.primitive, c.rotation, c.row, c.col) for c in response.candidates]
            assert qs == pytest.approx([c.decision.q_value for c in here.candidates], abs=1e-4)

            # heightmaps sent in the request (another scene and stamp), pushes only
            color2, depth2 = one_block(MODEL_GRID, (40, 12), 5)
            sent = executor.call(sent_state(MODEL_GRID, color2, depth2, 7_000_000_000), primitives=["push"], top_k=3)
            assert sent.success and to_nanoseconds(sent.state_stamp) == 7_000_000_000
            assert [c.primitive for c in sent.candidates] == ["push"] * 3
            grasps = executor.call(sent_state(MODEL_GRID, color2, depth2, 7_000_000_000, metadata=False),
                                   primitives=["grasp"])
            assert grasps.success and [c.primitive for c in grasps.candidates] == ["grasp"]
            (grasp,) = grasps.candidates
            assert 35 <= grasp.row <= 45 and 7 <= grasp.col <= 17, "a grasp on the block's cells"
            assert process.poll() is None
        assert "Traceback" not in log.read_text()
    finally:
        probe.close()


def bad_requests(grid):
    color, depth = one_block(grid)
    good = lambda: sent_state(grid, color, depth, 3_000_000_000)  # noqa: E731

    def edit(change):
        request = good()
        change(request)
        return request

    def wrong_metadata(r):
        r.metadata.width = grid.width + 4

    def nan_metadata(r):
        r.metadata.resolution = math.nan

    def short_data(r):
        r.depth.data = bytes(r.depth.data)[:-8]

    def other_stamp(r):
        r.depth.header.stamp = to_time_msg(4.0)

    def small_color(r):
        r.color = numpy_to_image(color[:-2], "rgb8", r.depth.header.stamp)

    def integer_depth(r):
        r.depth = numpy_to_image(np.zeros(grid.shape, np.uint16), "16UC1", r.color.header.stamp)

    def infinite_depth(r):
        d = depth.copy()
        d[3, 3] = np.inf
        r.depth = numpy_to_image(d, "32FC1", r.color.header.stamp)

    def no_depth(r):
        r.depth = Image()

    def foreign_grid(r):
        r.metadata.width = 0
        r.metadata.height = 0
        r.color = numpy_to_image(np.zeros((20, 20, 3), np.uint8), "rgb8", r.depth.header.stamp)
        r.depth = numpy_to_image(np.zeros((20, 20), np.float32), "32FC1", r.color.header.stamp)

    return [
        ("unknown primitive", edit(lambda r: setattr(r, "primitives", ["grasp", "throw"])), "unknown primitive"),
        ("unknown target", edit(lambda r: setattr(r, "target_shape", "teapot")), "unknown target_shape"),
        ("target on a 4-channel network", edit(lambda r: setattr(r, "target_shape", "cube")), "no target mask channel"),
        ("too many candidates", edit(lambda r: setattr(r, "top_k", 1000)), "top_k 1000"),
        ("metadata of the wrong size", edit(wrong_metadata), "metadata describes"),
        ("NaN in the metadata", edit(nan_metadata), "unusable metadata"),
        ("malformed depth", edit(short_data), "bytes"),
        ("colour and depth of two states", edit(other_stamp), "different stamps"),
        ("mismatched sizes", edit(small_color), "differ in size"),
        ("depth not in metres", edit(integer_depth), "32FC1"),
        ("an infinite height", edit(infinite_depth), "infinite"),
        ("colour without depth", edit(no_depth), "both"),
        ("off the policy's grid", edit(foreign_grid), "do not fit"),
    ], good


def test_bad_requests_are_refused_with_their_reason_and_the_node_keeps_serving(tmp_path):
    log = tmp_path / "policy.log"
    probe = RosProbe("service_bad_input")
    params = dict(FAST, eval="true", drive_cell="false", network="narrow", run_dir=str(tmp_path / "run"),
                  resolution=SMALL_GRID.resolution)
    try:
        executor = Executor(probe, SMALL_GRID)
        with node_process("policy_node.node", params=params, log_path=log) as process:
            executor.ready()
            cases, good = bad_requests(SMALL_GRID)
            for what, request, reason in cases:
                response = executor.call(request)
                assert not response.success and not response.candidates, what
                assert reason in response.message, (what, response.message)
                assert executor.call(good()).success, f"the node stopped serving after {what}"
            assert process.poll() is None
        text = log.read_text()
        assert "Traceback" not in text and "internal error" not in text
    finally:
        probe.close()


def test_served_candidates_are_learnt_from_their_typed_outcomes(tmp_path):
    """A learning policy driven by this executor: a served grasp's outcome and the next heightmaps make one step,
    learnt like the node's own; its DiagnosticArray copy is not learnt twice, an outcome of no served candidate and a
    busy rejection are not learnt, another rejection is (s' = s)."""
    run_dir, log = tmp_path / "run", tmp_path / "policy.log"
    probe = RosProbe("service_learning")
    params = dict(FAST, drive_cell="false", network="narrow", run_dir=str(run_dir), resolution=SMALL_GRID.resolution,
                  grasp_only="true", epsilon_start=0.0, epsilon_end=0.0, batch_size=2, checkpoint_every=1,
                  metrics_block=1)
    try:
        executor = Executor(probe, SMALL_GRID)
        with node_process("policy_node.node", params=params, log_path=log) as process:
            executor.ready()
            color, depth = one_block(SMALL_GRID)
            executor.publish_state(color, depth, 1_000_000_000)
            served = executor.latest(top_k=2)
            assert "updates learnt since" in served.model and served.model.startswith("fresh")
            chosen = served.candidates[1]  # the executor may take any candidate
            executor.report(chosen, 2_000_000_000, diagnostic_too=True, success=True, attempt=1, object_id=3,
                            object_shape="cube", lifted_shapes="cube", objects_removed=1, scene_objects=1)
            empty = np.full(SMALL_GRID.shape, np.nan, np.float32)
            executor.publish_state(color, empty, 2_500_000_000)  # s': the block is gone
            assert probe.wait_for(lambda: len(read_rows(run_dir / "attempts.csv")) >= 1, 60), log.read_text()[-3000:]
            (row,) = read_rows(run_dir / "attempts.csv")
            assert (row["primitive"], int(row["row"]), int(row["col"]), int(row["rotation"])) == \
                ("grasp", chosen.row, chosen.col, chosen.rotation)
            assert int(row["stamp_ns"]) == 1_000_000_000, "learnt on the state the candidate was chosen on"
            assert row["executed"] == "1" and row["success"] == "1" and float(row["reward"]) == 1.0
            assert row["changed"] == "1", "s' is the heightmap after the outcome"
            assert row["loss"] != "" and int(row["replay_size"]) == 1

            # an outcome at a pose no served candidate has: not learnt
            stray = served.candidates[0]
            stray.pose.pose.position.x += 0.05
            executor.report(stray, 3_000_000_000)
            # the next state's candidate, rejected busy (not learnt), then rejected for a reason (learnt, s' = s)
            response = executor.latest()
            assert to_nanoseconds(response.state_stamp) == 2_500_000_000
            (candidate,) = response.candidates
            busy = to_action_outcome(Outcome("grasp", False, "busy: a primitive is still executing", stamp_ns=3_100_000_000,
                                             x=candidate.pose.pose.position.x, y=candidate.pose.pose.position.y,
                                             z=candidate.pose.pose.position.z, yaw=0.0), 2_500_000_000)
            executor.outcome_pub.publish(busy)
            busy.header.stamp = to_time_msg(3.2)
            busy.executed, busy.message = False, "outside the executor's safety box"
            executor.outcome_pub.publish(busy)
            assert probe.wait_for(lambda: len(read_rows(run_dir / "attempts.csv")) >= 2, 60), log.read_text()[-3000:]
            probe.spin(1.0)
            rows = read_rows(run_dir / "attempts.csv")
            assert len(rows) == 2, rows
            assert rows[1]["executed"] == "0" and int(rows[1]["stamp_ns"]) == 2_500_000_000
            assert float(rows[1]["reward"]) == 0.0 and int(rows[1]["replay_size"]) == 2
            after = executor.latest()
            assert "updates learnt since" in after.model and after.model != served.model
            assert process.poll() is None
        text = log.read_text()
        assert "matches no served candidate" in text and "Traceback" not in text
        memory = DQNAgent.load(run_dir / "checkpoints")[0].memory
        assert len(memory) == 2
    finally:
        probe.close()


def rss_kib(pid: int) -> int:
    with open(f"/proc/{pid}/status") as status:
        return next(int(line.split()[1]) for line in status if line.startswith("VmRSS:"))


def test_1000_requests_from_4_clients_are_all_answered_and_memory_stays_flat(tmp_path):
    """Four clients, 250 requests each (the latest state, sent heightmaps, a bad one in every five), one outstanding
    per client as a blocking call has: every one answered, with candidates or a refusal that says why; the node's
    resident memory after the last is within 30 MB of what it was after the first 100."""
    log = tmp_path / "policy.log"
    probe = RosProbe("service_load_main")
    params = dict(FAST, eval="true", drive_cell="false", network="narrow", run_dir=str(tmp_path / "run"),
                  resolution=SMALL_GRID.resolution)
    clients = [RosProbe(f"service_load_{i}") for i in range(4)]
    try:
        executor = Executor(probe, SMALL_GRID)
        with node_process("policy_node.node", params=params, log_path=log) as process:
            executor.ready()
            color, depth = one_block(SMALL_GRID)
            executor.publish_state(color, depth, 1_000_000_000)
            executor.latest()
            cases, good = bad_requests(SMALL_GRID)
            answers, failures, rss = [], [], {}
            lock = threading.Lock()

            def client(index: int) -> None:
                own = Executor.__new__(Executor)
                own.probe, own.client = clients[index], clients[index].node.create_client(GetActionCandidates, SERVICE)
                try:
                    assert own.probe.wait_for(own.client.service_is_ready, 60)
                    for n in range(250):
                        kind = n % 5
                        if kind == 4:  # shared between the clients: sent as it is
                            response = own.call(cases[(index + n) % len(cases)][1])
                        else:
                            request = GetActionCandidates.Request() if kind in (0, 1) else good()
                            response = own.call(request, top_k=1 + n % 3)
                        with lock:
                            answers.append((kind, response.success, response.message, len(response.candidates)))
                            if len(answers) == 100:
                                rss["first"] = rss_kib(process.pid)
                except BaseException as error:  # noqa: BLE001 - reported by the main thread
                    failures.append(repr(error))

            threads = [threading.Thread(target=client, args=(i,)) for i in range(4)]
            for thread in threads:
                thread.start()
            for thread in threads:
                thread.join(timeout=900)
            assert not failures, failures[:3]
            rss["last"] = rss_kib(process.pid)
            assert len(answers) == 1000
            for kind, success, message, count in answers:
                if kind == 4:
                    assert not success and message, "a bad request is refused with its reason"
                else:
                    assert success and count >= 1, message
            assert rss["last"] - rss["first"] < 30 * 1024, rss
            refused = sum(1 for _, success, _, _ in answers if not success)
            print(f"1000 requests: {1000 - refused} answered with candidates, {refused} refused with a reason; "
                  f"policy_node RSS {rss['first'] / 1024:.1f} MiB after 100, {rss['last'] / 1024:.1f} MiB after 1000")
            assert process.poll() is None
        assert "Traceback" not in log.read_text()
    finally:
        for other in clients:
            other.close()
        probe.close()


def test_the_service_answers_while_the_policy_drives_its_cell(tmp_path):
    """drive_cell (the default): the node's own loop goes on through requests made beside it, and the outcomes that
    come in both forms, as the sim publishes them, are each taken once."""
    from test_policy_node import GRID as FAKE_GRID
    from test_policy_node import POLICY_PARAMS, FakeCell, read_csv

    from cell_contract.outcome import from_status

    run_dir, log = tmp_path / "run", tmp_path / "policy.log"
    probe = RosProbe("service_beside_the_loop")
    try:
        cell = FakeCell(probe)
        typed_pub = probe.publisher(names.ACTION_OUTCOME, ActionOutcome)

        def both_forms(array):  # the typed copy of every outcome, published after the DiagnosticArray
            for status in array.status:
                typed_pub.publish(to_action_outcome(from_status(status, to_nanoseconds(array.header.stamp))))

        probe.node.create_subscription(DiagnosticArray, names.OUTCOME, both_forms, 20)
        client = probe.node.create_client(GetActionCandidates, SERVICE)
        params = dict(POLICY_PARAMS, run_dir=str(run_dir), max_attempts=6)
        with node_process("policy_node.node", params=params, log_path=log) as process:
            assert probe.wait_for(client.service_is_ready, 90) and probe.wait_for_subscribers(typed_pub, 60)
            answers = []
            deadline = time.monotonic() + 240
            while cell.attempts < 6 and time.monotonic() < deadline:
                future = client.call_async(GetActionCandidates.Request(primitives=["grasp"], top_k=2))
                assert probe.wait_for(future.done, 60), "the service did not answer"
                answers.append(future.result())
            assert cell.attempts == 6, f"the loop stopped at {cell.attempts} attempts beside {len(answers)} requests"
            assert probe.wait_for(lambda: len(read_csv(run_dir / "attempts.csv")) >= 6 if (run_dir / "attempts.csv")
                                  .is_file() else False, 60)
            probe.spin(1.0)
            assert process.poll() is None
        rows = read_csv(run_dir / "attempts.csv")
        assert [int(r["action"]) for r in rows] == list(range(1, 7)), "one step per command, none twice"
        served = [a for a in answers if a.success]
        assert served, "requests on the latest state were answered while the loop ran"
        for answer in served:
            for candidate in answer.candidates:
                check_candidate_geometry(candidate, FAKE_GRID, answer.state_stamp)
        text = log.read_text()
        assert "unexpected" not in text and "another command" not in text and "Traceback" not in text
    finally:
        probe.close()
