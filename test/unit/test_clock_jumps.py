"""Clocks that jump, in policy_node.loop without ROS: a sim whose clock went back (restarted under the same cell
name) never has its outcome or s' learnt with a state of its predecessor's; a wall clock set back or forward
neither fires nor delays a time-out (they run on time.monotonic), and stamps still pair s, outcome and s'."""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch

from cell_contract.grid import HeightmapGrid, Workspace
from cell_contract.outcome import Outcome
from policy_node.agent import AgentConfig, DQNAgent
from policy_node.loop import WAIT_NEXT_STATE, WAIT_OUTCOME, WAIT_SIM, CellLoop, OnlineLoop, Pending, Step
from policy_node.state import Observation

SIZE = 32
GRID = HeightmapGrid(Workspace(0.0, SIZE * 0.002, 0.0, SIZE * 0.002, 0.0, 0.4), 0.002)
SECOND = 10**9


def scene(seed: int, stamp_ns: int) -> Observation:
    rng = np.random.default_rng(seed)
    depth = np.zeros((SIZE, SIZE), np.float32)
    r, c = rng.integers(4, SIZE - 4, 2)
    depth[r - 3:r + 3, c - 3:c + 3] = rng.uniform(0.02, 0.05)
    return Observation(rng.integers(0, 255, (SIZE, SIZE, 3), dtype=np.uint8), depth, stamp_ns=stamp_ns)


def make_loop() -> OnlineLoop:
    torch.set_num_threads(1)
    return OnlineLoop(DQNAgent(AgentConfig(network="small", num_rotations=4, batch_size=0, epsilon_start=0.0,
                                           epsilon_end=0.0, seed=1)))


def outcome_for(pending: Pending, stamp_ns: int) -> Outcome:
    x, y, z, yaw = pending.pose
    return Outcome(pending.decision.primitive, True, x=x, y=y, z=z, yaw=yaw, stamp_ns=stamp_ns, success=True)


def test_an_outcome_from_a_restarted_sim_is_not_learnt_with_its_predecessors_state():
    """The old sim's state at 100 s; the sim is restarted (its clock starts again) and executes the command in
    flight on its own scene: that outcome (at 2 s) and the s' after it are another episode's. Without the
    stamp check in OnlineLoop.on_outcome the step (s at 100 s, s' at 3 s) is completed and learnt."""
    loop = make_loop()
    cell = CellLoop(GRID)
    old = loop.on_state(cell, scene(0, 100 * SECOND))
    loop.sent(cell)
    step, warning = loop.on_outcome(cell, outcome_for(old, 2 * SECOND))
    assert step is None and "restarted sim" in warning
    assert cell.pending is None and cell.outcome is None and cell.counts["timeouts"] == 1
    assert cell.counts["attempts"] == 0, "nothing counted for the old command"
    first_of_new_sim = scene(1, 3 * SECOND)
    pending = loop.on_state(cell, first_of_new_sim)
    assert isinstance(pending, Pending) and pending.state is first_of_new_sim and cell.phase == WAIT_SIM
    assert len(loop.agent.memory) == 0 and loop.agent.updates == 0

    # the new sim's episode then goes on as usual
    loop.sent(cell)
    step, warning = loop.on_outcome(cell, outcome_for(pending, 4 * SECOND))
    assert step is None and warning is None and cell.phase == WAIT_NEXT_STATE
    step = loop.on_state(cell, scene(2, 5 * SECOND))
    assert isinstance(step, Step) and step.pending.state is first_of_new_sim
    assert step.pending.state.stamp_ns <= step.outcome.stamp_ns <= step.next_state.stamp_ns


def test_a_state_from_a_restarted_sim_is_seen_as_the_clock_going_back():
    loop = make_loop()
    cell = CellLoop(GRID)
    loop.on_state(cell, scene(0, 100 * SECOND))
    loop.sent(cell)
    assert not loop.clock_went_back(cell, scene(1, 101 * SECOND))
    assert loop.clock_went_back(cell, scene(1, 1 * SECOND))
    loop.on_outcome(cell, outcome_for(cell.pending, 102 * SECOND))
    assert cell.phase == WAIT_NEXT_STATE and loop.clock_went_back(cell, scene(2, 1 * SECOND))


@pytest.mark.parametrize("jump_s", [3600.0, -3600.0])
def test_the_time_outs_do_not_see_a_wall_clock_jump(monkeypatch, jump_s):
    """The node's watchdog compares CellLoop.waited() with outcome_timeout / state_timeout: a wall clock set an
    hour forward would fire them at once, an hour back would hold them for an hour, if they read time.time."""
    loop = make_loop()
    cell = CellLoop(GRID)
    pending = loop.on_state(cell, scene(0, 10 * SECOND))
    loop.sent(cell)
    assert cell.phase == WAIT_OUTCOME
    wall = time.time()
    monkeypatch.setattr(time, "time", lambda: wall + jump_s)  # every reader of time.time sees the jump
    monkeypatch.setattr(time, "time_ns", lambda: int((wall + jump_s) * 1e9))
    assert 0.0 <= cell.waited() < 60.0, cell.waited()
    assert 0.0 <= time.monotonic() - pending.sent < 60.0
    # and across the jump the step still pairs by sim stamps: s at 10 s, outcome at 12 s, s' at 12 s
    loop.on_outcome(cell, outcome_for(pending, 12 * SECOND))
    assert cell.phase == WAIT_NEXT_STATE and 0.0 <= cell.waited() < 60.0
    step = loop.on_state(cell, scene(1, 12 * SECOND))
    assert isinstance(step, Step) and step.next_state.stamp_ns == 12 * SECOND
