"""policy_node.loop without ROS: decide -> outcome -> s' -> next decision -> learn, rejections, lost s',
time-outs, the avoid list, and two cells sharing one agent."""

import math

import numpy as np
import pytest
import torch

from cell_contract.grid import HeightmapGrid, Workspace
from cell_contract.outcome import Outcome
from policy_node.agent import AgentConfig, DQNAgent
from policy_node.loop import (
    AVOID_LIMIT, DONE, WAIT_NEXT_STATE, WAIT_OUTCOME, WAIT_SIM, WAIT_STATE, CellLoop, OnlineLoop, Pending, Step,
)
from policy_node.rewards import label
from policy_node.state import Observation

torch.set_num_threads(2)
SIZE = 32
GRID = HeightmapGrid(Workspace(0.0, SIZE * 0.002, 0.0, SIZE * 0.002, 0.0, 0.4), 0.002)


def scene(seed: int, stamp_ns: int) -> Observation:
    rng = np.random.default_rng(seed)
    color = np.full((SIZE, SIZE, 3), 100, np.uint8)
    depth = np.zeros((SIZE, SIZE), np.float32)
    for _ in range(3):
        r, c = rng.integers(4, SIZE - 4, 2)
        color[r - 3:r + 3, c - 3:c + 3] = rng.integers(0, 255, 3)
        depth[r - 3:r + 3, c - 3:c + 3] = rng.uniform(0.02, 0.05)
    return Observation(color, depth, stamp_ns=stamp_ns)


def make_loop(**overrides) -> OnlineLoop:
    config = dict(network="small", num_rotations=4, batch_size=0, epsilon_start=0.0, epsilon_end=0.0, seed=1)
    config.update(overrides)
    return OnlineLoop(DQNAgent(AgentConfig(**config)))


def outcome_for(pending: Pending, stamp_ns: int, **fields) -> Outcome:
    x, y, z, yaw = pending.pose
    return Outcome(pending.decision.primitive, fields.pop("executed", True), x=x, y=y, z=z, yaw=yaw,
                   stamp_ns=stamp_ns, **fields)


def test_a_full_cycle_decides_on_s_prime_before_learning_and_learns_with_its_max_q():
    loop = make_loop()
    agent, cell = loop.agent, CellLoop(GRID)
    first = loop.on_state(cell, scene(0, 100))
    assert isinstance(first, Pending) and cell.phase == WAIT_SIM and cell.pending is first
    assert first.pose[:2] == tuple(float(v) for v in GRID.cell_center(first.decision.row, first.decision.col))
    loop.sent(cell)
    assert cell.phase == WAIT_OUTCOME

    # executed, scene changed: s' is the first state stamped at or after the outcome
    step, warning = loop.on_outcome(cell, outcome_for(first, 200, success=first.decision.primitive == "grasp"))
    assert step is None and warning is None and cell.phase == WAIT_NEXT_STATE
    assert loop.on_state(cell, scene(1, 150)) is None  # older than the outcome: not s'
    s_prime = scene(2, 250)
    step = loop.on_state(cell, s_prime)
    assert isinstance(step, Step) and step.next_state is s_prime and step.result.changed
    assert step.next_pending is cell.pending and step.next_pending.state is s_prime and cell.phase == WAIT_SIM
    # decided twice, learnt nothing yet: the next command goes out before the update
    assert (agent.steps, agent.updates, len(agent.memory)) == (2, 0, 0)
    assert step.action == 1 and step.attempt == (1 if first.decision.primitive == "grasp" else 0)

    stats = loop.learn(step)
    assert agent.updates == 1 and len(agent.memory) == 1
    expected = label(step.result.reward, step.next_pending.decision.max_q, agent.config.gamma, step.result.future)
    assert step.result.future and stats.label == pytest.approx(expected)
    assert loop.learn(step) is stats and agent.updates == 1  # once only

    # and on: the next command's outcome completes the next step
    loop.sent(cell)
    second = cell.pending
    loop.on_outcome(cell, outcome_for(second, 300))
    step2 = loop.on_state(cell, scene(3, 300))
    assert step2.pending is second and step2.action == 2 and step2.next_pending is not None


def test_a_rejection_is_learnt_before_the_next_decision_on_the_same_state_and_avoided():
    loop = make_loop()
    cell = CellLoop(GRID)
    s = scene(0, 100)
    pending = loop.on_state(cell, s)
    loop.sent(cell)
    step, warning = loop.on_outcome(cell, outcome_for(pending, 110, executed=False, message="outside workspace"))
    assert "rejected" in warning and cell.counts["rejected"] == 1
    assert step.learnt and loop.agent.updates == 1 and step.next_state is s and step.result.reward == 0.0
    d = pending.decision
    assert cell.avoid == [(d.primitive_index, d.rotation, d.row, d.col)]
    assert step.next_pending.state is s and step.reuse is not None
    assert (step.next_pending.decision.rotation, step.next_pending.decision.row, step.next_pending.decision.col) != (
        d.rotation, d.row, d.col)


def test_busy_is_not_learnt_and_the_avoid_list_is_capped():
    loop = make_loop()
    cell = CellLoop(GRID)
    pending = loop.on_state(cell, scene(0, 100))
    loop.sent(cell)
    step, warning = loop.on_outcome(cell, outcome_for(pending, 110, executed=False, message="busy: executing"))
    assert step is None and cell.pending is None and cell.phase == WAIT_STATE and loop.agent.updates == 0
    pending = loop.act(cell, cell.latest)
    loop.agent.eval_mode = True  # the list grows in eval mode too; skip the updates to keep this quick
    for k in range(AVOID_LIMIT + 5):
        loop.sent(cell)
        step, _ = loop.on_outcome(cell, outcome_for(cell.pending, 200 + k, executed=False, message="unreachable"))
    assert len(cell.avoid) == AVOID_LIMIT


def test_a_lost_s_prime_waits_for_a_state_of_the_scene_after_the_action_and_a_time_out_resynchronises():
    loop = make_loop()
    cell = CellLoop(GRID)
    pending = loop.on_state(cell, scene(0, 100))
    loop.sent(cell)
    loop.on_outcome(cell, outcome_for(pending, 500, success=False))
    # newer than s, older than the outcome: an idle frame shown before the command reached the sim, the scene
    # before the action; acting on it would run the next command in a scene that has since changed
    before_the_action = scene(1, 300)
    assert loop.on_state(cell, before_the_action) is None
    step = loop.state_lost(cell)
    assert cell.counts["lost_states"] == 1 and step.next_state is None and not step.result.future
    assert step.next_pending is None and cell.phase == WAIT_STATE and cell.latest is None and cell.avoid == []
    loop.learn(step)
    after = loop.on_state(cell, scene(2, 600))  # the next frame, of the scene after the action
    assert after is not None and after.state.stamp_ns == 600
    loop.sent(cell)
    assert loop.outcome_timeout(cell) is None  # no state since the command: wait for one
    assert cell.counts["timeouts"] == 1 and cell.phase == WAIT_STATE and cell.latest is None


def test_a_time_out_does_not_act_on_a_state_that_may_predate_the_command():
    """An outcome that never came (a partition, a hung sim) may be for a command the sim did run: a state stamped
    after the command's state but before the sim ran it shows the scene before the action, so after the
    time-out the loop waits for the next state instead of acting on it."""
    loop = make_loop()
    cell = CellLoop(GRID)
    loop.on_state(cell, scene(0, 100))
    loop.sent(cell)
    assert loop.on_state(cell, scene(1, 200)) is None  # an idle frame shown before the command reached the sim
    assert loop.outcome_timeout(cell) is None and cell.phase == WAIT_STATE and cell.latest is None
    assert loop.on_state(cell, scene(2, 900)).state.stamp_ns == 900  # the next one is acted on


def test_two_cells_share_one_agent_and_memory_but_not_their_loop_state():
    loop = make_loop()
    a, b = CellLoop(GRID, max_attempts=1), CellLoop(GRID)
    pa, pb = loop.on_state(a, scene(0, 10)), loop.on_state(b, scene(5, 10))
    loop.sent(a)
    loop.sent(b)
    loop.on_outcome(a, outcome_for(pa, 20, success=True))
    step_a = loop.on_state(a, scene(1, 30))
    loop.on_outcome(b, outcome_for(pb, 20, executed=False, message="unreachable"))
    loop.learn(step_a)
    assert len(loop.agent.memory) == 2 and b.phase == WAIT_SIM and b.avoid and not a.avoid
    if pa.decision.primitive == "grasp":
        assert a.finished() and a.phase == DONE and step_a.next_pending is None
    assert a.counts["rejected"] == 0 and b.counts["rejected"] == 1


def test_targeted_reward_follows_the_sim_or_the_shape():
    loop = make_loop(grasp_only=True)
    cell = CellLoop(GRID)
    pending = loop.on_state(cell, scene(0, 10))
    loop.sent(cell)
    loop.on_outcome(cell, outcome_for(pending, 20, success=True, object_shape="cube"), target="cylinder")
    step = loop.on_state(cell, scene(1, 30), target="cylinder")
    assert step.result.reward == loop.reward_config.wrong_object_reward and not step.target_hit
    assert not math.isnan(step.result.reward)
