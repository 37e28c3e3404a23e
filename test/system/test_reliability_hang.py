"""A node that hangs: SIGSTOP the sim in the middle of a primitive, the heightmap node, one fleet cell's sim,
for longer than the policy's time-outs, then SIGCONT; and a sim that is only slow.

The policy tells a hung node from a slow one by DDS liveliness (cell_contract/liveliness.py): a stopped process
stops asserting its writers' lease and the policy logs the lapse about 2 s later; a slow sim keeps it, and its
time-out line says "slow, not hung". While a node is hung the policy asks for no new scene (the frames queued
in the stopped node would show a scene that request replaced). Its record stays true to the sim's: every
attempts.csv row is one outcome the sim published, none twice, s and s' on either side of it
(fault_checks.assert_learnt_once_and_in_order). The fixes these guard: the liveliness watches and their log
lines, and `CellPort.request_frame` holding back while a node is hung.
"""

from __future__ import annotations

import os
import re
import signal
import time
from contextlib import contextmanager
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped

from cell_contract import names
from cell_contract.qos import stream_qos
from fault_checks import assert_learnt_once_and_in_order, outcomes_of, pause, read_rows, resume, text_of
from grasp_cell.cell.fleet import FleetSpec, cell_processes, learner_processes
from grasp_cell.cell.launcher import CellProcesses
from ros_probe import RosProbe

GRID = {"resolution": 0.004}
SIM = {"camera_width": 160, "camera_height": 120, "num_objects": 4, "real_time_factor": 1.0}
POLICY = {"threads": 1, "learn_threads": 1, "seed": 2, "request_frame_after": 1.0, "checkpoint_every": 0,
          "grasp_only": "true", **GRID}
HUNG_FOR_S = 9.0  # > outcome_timeout / state_timeout + the 2 s liveliness lease + request_frame_after
ASKED = "asking for a new scene"


@contextmanager
def nodes(processes: CellProcesses):
    """Started; whatever happens, resumed (a stopped group ignores SIGINT) and every process group gone after."""
    try:
        yield processes.start()
    finally:
        for proc in processes.processes.values():
            try:
                os.killpg(proc.pid, signal.SIGCONT)
            except ProcessLookupError:
                pass
        processes.stop(timeout=15)
        for proc in processes.processes.values():
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


class Watch:
    """A probe on one cell's commands and outcomes (`ns` = its namespace, '' for a single cell)."""

    def __init__(self, name: str, namespaces=("",)):
        self.probe = RosProbe(name)
        self.commands: dict[str, list[float]] = {}
        for ns in namespaces:
            self.commands[ns] = []
            for topic in (names.GRASP_COMMAND, names.PUSH_COMMAND):
                self.probe.node.create_subscription(PoseStamped, self.topic(topic, ns),
                                                    lambda m, n=ns: self.commands[n].append(time.monotonic()),
                                                    stream_qos(200))
            self.probe.subscribe(self.topic(names.OUTCOME, ns), DiagnosticArray, depth=200)

    @staticmethod
    def topic(name: str, ns: str) -> str:
        return names.absolute(name, ns) if ns else name

    def outcomes(self, ns: str = "") -> list:
        return self.probe.messages[self.topic(names.OUTCOME, ns)]

    def wait_mid_primitive(self, ns: str = "", timeout: float = 90.0) -> None:
        """Until the cell answered twice and then got a new command (the arm is moving: >= 1.5 s a primitive)."""
        assert self.probe.wait_for(lambda: len(self.outcomes(ns)) >= 2, timeout), f"no outcomes on {ns or '/'}"
        sent = len(self.commands[ns])
        assert self.probe.wait_for(lambda: len(self.commands[ns]) > sent, 30), "no further command"

    def when(self, path: Path, text: str, timeout: float) -> float | None:
        """Spin until `text` is in the log at `path`; the monotonic time it was seen, or None."""
        found = self.probe.wait_for(lambda: text in text_of(path), timeout)
        return time.monotonic() if found else None


def single_cell(tmp_path: Path, sim: dict, policy: dict) -> CellProcesses:
    return CellProcesses(int(os.environ["ROS_DOMAIN_ID"]), tmp_path / "logs",
                         {"grasp_sim_node": sim, "heightmap_node": GRID, "policy_node": policy})


def test_a_sim_stopped_mid_primitive_is_noticed_waited_for_and_commanded_again(tmp_path):
    sim = dict(SIM, seed=4, camera_rate=0.0)  # no idle frame: only the sim's resumption brings the next state
    policy = dict(POLICY, run_dir=str(tmp_path / "run"), outcome_timeout=4.0)
    log = tmp_path / "logs" / "policy_node.log"
    watch = Watch("hang_probe_sim")
    try:
        with nodes(single_cell(tmp_path, sim, policy)) as cell:
            watch.wait_mid_primitive()
            answered, asked = len(watch.outcomes()), text_of(log).count(ASKED)
            stopped = pause(cell.processes["grasp_sim_node"].pid)
            lapse = watch.when(log, "grasp_sim_node: no DDS liveliness", 10)
            assert lapse is not None, text_of(log)[-2000:]
            assert watch.when(log, "re-synchronising (grasp_sim_node not alive", 10), text_of(log)[-2000:]
            watch.probe.spin(max(0.0, stopped + HUNG_FOR_S - time.monotonic()))
            assert len(watch.outcomes()) == answered, "a stopped sim answered"
            assert text_of(log).count(ASKED) == asked, "asked a hung sim for a new scene"
            commands = len(watch.commands[""])
            resumed = resume(cell.processes["grasp_sim_node"].pid)
            back = watch.when(log, "grasp_sim_node back after", 10)
            assert back is not None, text_of(log)[-2000:]
            assert watch.probe.wait_for(lambda: len(watch.commands[""]) > commands, 30), text_of(log)[-2000:]
            acted = watch.commands[""][commands] - resumed
            assert watch.probe.wait_for(lambda: len(watch.outcomes()) >= answered + 3, 60), text_of(log)[-2000:]
            assert cell.dead() == [], text_of(log)[-2000:]
        text = text_of(log)
        assert "Traceback" not in text
        # the late outcome is for a command the policy had forgotten: ignored, neither learnt nor counted
        # (or, when the policy chose the same pose again on the unchanged scene, for a command decided after it)
        assert any(said in text for said in ("outcome while wait", "outcome for another command",
                                             "outcome stamped before the state it was decided on")), text[-3000:]
        assert_learnt_once_and_in_order(read_rows(tmp_path / "run" / "attempts.csv"), outcomes_of(watch.outcomes()))
        print(f"lapse logged {lapse - stopped:.1f} s after SIGSTOP; back logged {back - resumed:.2f} s and the next "
              f"command {acted:.2f} s after SIGCONT")
    finally:
        watch.probe.close()


def test_a_stopped_heightmap_node_is_noticed_and_s_prime_is_not_taken_from_another_scene(tmp_path):
    sim = dict(SIM, seed=6, camera_rate=1.0)  # idle frames queue up in the stopped heightmap node
    policy = dict(POLICY, run_dir=str(tmp_path / "run"), state_timeout=3.0)
    log = tmp_path / "logs" / "policy_node.log"
    watch = Watch("hang_probe_heightmap")
    try:
        with nodes(single_cell(tmp_path, sim, policy)) as cell:
            watch.wait_mid_primitive()
            answered, asked = len(watch.outcomes()), text_of(log).count(ASKED)
            stopped = pause(cell.processes["heightmap_node"].pid)
            lapse = watch.when(log, "heightmap_node: no DDS liveliness", 10)
            assert lapse is not None, text_of(log)[-2000:]
            assert watch.probe.wait_for(lambda: len(watch.outcomes()) > answered, 15), "the sim did not answer"
            assert watch.when(log, "learning without s' (grasp_sim_node alive: slow, not hung; heightmap_node not "
                                   "alive", 15), text_of(log)[-2000:]
            watch.probe.spin(max(0.0, stopped + HUNG_FOR_S - time.monotonic()))
            assert text_of(log).count(ASKED) == asked, "asked for a new scene while the heightmap node was stopped"
            commands = len(watch.commands[""])
            resumed = resume(cell.processes["heightmap_node"].pid)
            assert watch.when(log, "heightmap_node back after", 10), text_of(log)[-2000:]
            assert watch.probe.wait_for(lambda: len(watch.commands[""]) > commands, 30), text_of(log)[-2000:]
            acted = watch.commands[""][commands] - resumed
            assert watch.probe.wait_for(lambda: len(watch.outcomes()) >= answered + 3, 60), text_of(log)[-2000:]
            assert cell.dead() == []
        assert "Traceback" not in text_of(log)
        rows = read_rows(tmp_path / "run" / "attempts.csv")
        assert_learnt_once_and_in_order(rows, outcomes_of(watch.outcomes()))
        assert any(row["next_stamp_ns"] == "" for row in rows), "the step whose s' was lost is learnt without one"
        print(f"lapse logged {lapse - stopped:.1f} s after SIGSTOP; next command {acted:.2f} s after SIGCONT")
    finally:
        watch.probe.close()


def test_a_slow_sim_times_out_as_slow_not_hung(tmp_path):
    # a primitive of about 1.5 s sim time takes about 30 s of wall time at 0.05: far past outcome_timeout
    sim = dict(SIM, seed=4, camera_rate=0.0, real_time_factor=0.05)
    policy = dict(POLICY, run_dir=str(tmp_path / "run"), outcome_timeout=3.0)
    log = tmp_path / "logs" / "policy_node.log"
    watch = Watch("hang_probe_slow")
    try:
        with nodes(single_cell(tmp_path, sim, policy)) as cell:
            assert watch.when(log, "no outcome for", 90), text_of(log)[-2000:]
            line = re.search(r"no outcome for .*", text_of(log)).group(0)
            assert "grasp_sim_node alive: slow, not hung" in line, line
            assert "no DDS liveliness" not in text_of(log)
            assert cell.dead() == []
    finally:
        watch.probe.close()


def test_a_fleet_cell_whose_sim_is_stopped_is_noticed_while_the_other_cell_goes_on(tmp_path):
    spec = FleetSpec(name="fleet", attempts=1000, cells=2, out=tmp_path,
                     node_params={"grasp_sim_node": dict(SIM, camera_rate=1.0), "heightmap_node": GRID,
                                  "policy_node": dict(POLICY, outcome_timeout=4.0, threads=1)})
    domain, env = int(os.environ["ROS_DOMAIN_ID"]), dict(os.environ)
    cells = [cell_processes(spec, k, domain, env) for k in range(2)]
    learner = learner_processes(spec, domain, env)
    log = spec.run_dir / "logs" / "policy_node.log"
    watch = Watch("hang_probe_fleet", namespaces=("/cell_0", "/cell_1"))
    try:
        with nodes(cells[0]), nodes(cells[1]) as stopped_cell, nodes(learner):
            watch.wait_mid_primitive("/cell_1", timeout=120)
            answered, others = len(watch.outcomes("/cell_1")), len(watch.outcomes("/cell_0"))
            stopped = pause(stopped_cell.processes["grasp_sim_node"].pid)
            lapse = watch.when(log, "cell_1: grasp_sim_node: no DDS liveliness", 10)
            assert lapse is not None, text_of(log)[-2000:]
            assert watch.when(log, "cell_1: no outcome for", 10), text_of(log)[-2000:]
            assert "(cell_1: grasp_sim_node not alive" in re.search(r"cell_1: no outcome for .*", text_of(log)).group(0)
            # below the 20 s DDS participant lease: the learner keeps the stopped sim's endpoints, no restart is seen
            watch.probe.spin(max(0.0, stopped + HUNG_FOR_S - time.monotonic()))
            assert len(watch.outcomes("/cell_1")) == answered
            assert len(watch.outcomes("/cell_0")) > others, "the other cell stood still while cell_1 hung"
            during = len(watch.outcomes("/cell_0")) - others
            commands = len(watch.commands["/cell_1"])
            resumed = resume(stopped_cell.processes["grasp_sim_node"].pid)
            assert watch.when(log, "cell_1: grasp_sim_node back after", 10), text_of(log)[-2000:]
            assert watch.probe.wait_for(lambda: len(watch.commands["/cell_1"]) > commands, 30), text_of(log)[-2000:]
            acted = watch.commands["/cell_1"][commands] - resumed
            assert watch.probe.wait_for(lambda: len(watch.outcomes("/cell_1")) >= answered + 3, 60), text_of(log)[-2000:]
            assert not any(group.dead() for group in (*cells, learner)), text_of(log)[-2000:]
        assert "Traceback" not in text_of(log) and "the cell restarted" not in text_of(log)
        for k in range(2):
            rows = read_rows(spec.run_dir / "attempts.csv", cell=f"cell_{k}")
            assert_learnt_once_and_in_order(rows, outcomes_of(watch.outcomes(f"/cell_{k}")))
        print(f"cell_1's lapse logged {lapse - stopped:.1f} s after SIGSTOP; cell_0 answered {during} commands "
              f"meanwhile; cell_1 commanded again {acted:.2f} s after SIGCONT")
    finally:
        watch.probe.close()
