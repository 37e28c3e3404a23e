"""A single cell's learning off the acting path (policy_node.loop with learn_in_loop=False, policy_node.learner):
every completed step reaches the replay memory exactly once and in order, rejected ones included, and the run
record checkpoints only what the learner has recorded."""

import json
import threading

import numpy as np
import torch

from cell_contract.outcome import Outcome
from policy_node.agent import AgentConfig, DQNAgent
from policy_node.attempt_log import RunRecord
from policy_node.learner import Learner
from policy_node.loop import WAIT_SIM, CellLoop, OnlineLoop, Pending, Step
from test_policy_loop import GRID, outcome_for, scene

torch.set_num_threads(1)


def _loop(**overrides) -> OnlineLoop:
    config = dict(network="shared", num_rotations=4, batch_size=2, epsilon_start=0.3, epsilon_end=0.3, seed=5,
                  learn_threads=1, threads=1)
    config.update(overrides)
    agent = DQNAgent(AgentConfig(**config))
    agent.start_acting_copy()
    return OnlineLoop(agent, learn_in_loop=False)


def _drive(loop: OnlineLoop, cell: CellLoop, actions: int, on_step, reject_every: int = 4) -> list[Step]:
    """Act as a cell would: every `reject_every`-th command is rejected (s' = s), the others executed with a
    new frame after the outcome; each completed step goes to `on_step` at once (as the node hands it over)."""
    steps, stamp = [], 100
    pending = loop.on_state(cell, scene(0, stamp))
    for k in range(actions):
        assert isinstance(pending, Pending) and cell.phase == WAIT_SIM
        loop.sent(cell)
        stamp += 100
        if (k + 1) % reject_every == 0:
            step, _ = loop.on_outcome(cell, outcome_for(pending, stamp, executed=False, message="out of reach"))
        else:
            loop.on_outcome(cell, outcome_for(pending, stamp, success=k % 3 == 0))
            step = loop.on_state(cell, scene(k + 1, stamp))
        assert isinstance(step, Step)
        steps.append(step)
        on_step(step)
        pending = step.next_pending
    return steps


def test_every_step_is_learnt_once_in_order_by_the_learner_thread_and_none_in_the_loop():
    loop = _loop()
    agent, cell = loop.agent, CellLoop(GRID)
    learnt: list[Step] = []
    done = threading.Event()
    learner = Learner(loop, 1.0, lambda label, step: (learnt.append(step), done.set()), max_backlog=10**6)
    # the acting thread never trains: a rejected step too goes to the learner (the avoid list keeps it from
    # being chosen again)
    updates_seen = []
    steps = _drive(loop, cell, 24, lambda step: (updates_seen.append(step.learnt), learner.submit("", step)))
    assert learner.close()
    assert not any(updates_seen), "a step was learnt on the acting thread"
    rejected = [s for s in steps if not s.outcome.executed]
    assert len(rejected) == 6
    assert learnt == steps  # each once, in the order the cell completed them
    assert all(s.learnt for s in steps)
    assert learner.stats()["steps_learnt"] == 24 and learner.stats()["updates"] == 24
    memory = agent.memory
    assert memory.total_added == len(memory) == 24
    stored = memory.get(list(range(24)))
    assert [(e.rotation, e.row, e.col) for e in stored] == [
        (s.pending.decision.rotation, s.pending.decision.row, s.pending.decision.col) for s in steps]
    # each experience's state is the one its action was decided on
    assert all(np.allclose(e.state.depth, s.pending.state.depth, atol=1e-3) for e, s in zip(stored, steps))
    assert agent.updates == 24


def test_a_learner_behind_the_cell_stores_every_step_and_says_how_many_it_did_not_train():
    loop = _loop(batch_size=0)
    cell = CellLoop(GRID)
    gate = threading.Event()
    first = []
    learner = Learner(loop, 1.0, lambda label, step: (first or (first.append(1), gate.wait(30))), max_backlog=2)
    steps = _drive(loop, cell, 10, lambda step: learner.submit("", step))
    gate.set()
    assert learner.close()
    stats = learner.stats()
    assert stats["steps_learnt"] == 10 and loop.agent.memory.total_added == 10
    assert stats["skipped_for_backlog"] > 0 and stats["updates"] + stats["skipped_for_backlog"] == 10
    assert stats["achieved_updates_per_attempt"] < 1.0 and stats["max_backlog_seen"] >= 2
    assert all(s.learnt for s in steps)


def test_the_checkpoint_counts_the_recorded_steps_not_the_cell_ahead_of_them(tmp_path):
    """The acting thread completes steps (and moves the cell's counters) before the learner records them: a
    checkpoint taken then counts only what its replay memory holds, so a resumed run neither loses nor repeats
    an attempt."""
    loop = _loop(batch_size=0)
    cell = CellLoop(GRID)
    record = RunRecord(tmp_path, loop.agent, cell, metrics_block=50, algo_name="", resumed=False, log=lambda text: None)
    held: list[Step] = []
    steps = _drive(loop, cell, 8, held.append, reject_every=100)
    for step in held[:5]:  # the learner has learnt and recorded 5; the cell has completed 8
        loop.learn(step)
        record.record(step, "0")
    record.save_checkpoint()
    payload = DQNAgent.read_checkpoint(tmp_path / "checkpoints")
    extra = json.loads(payload["extra"])
    assert extra["actions"] == 5 and len(loop.agent.memory) == 5
    assert extra["attempts"] == steps[4].attempt and cell.counts["attempts"] == steps[7].attempt
    assert extra["attempts"] + extra["pushes"] == 5
    record.close()


def test_outcomes_are_matched_to_their_own_command():
    """The learner's lag does not loosen the loop: an outcome for another pose is ignored as before."""
    loop = _loop()
    cell = CellLoop(GRID)
    pending = loop.on_state(cell, scene(0, 100))
    loop.sent(cell)
    x, y, z, yaw = pending.pose
    step, warning = loop.on_outcome(cell, Outcome(pending.decision.primitive, True, x=x + 0.01, y=y, z=z, yaw=yaw,
                                                  stamp_ns=200))
    assert step is None and "another command" in warning
