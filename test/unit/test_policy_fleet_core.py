"""The fleet's ROS-free core: batched decisions equal single ones, deferred decisions in the loop, and the
learner thread's replay ratio and backlog rule."""

import copy
import json
import csv
import math
import time
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from cell_contract.grid import HeightmapGrid, Workspace
from cell_contract.outcome import Outcome
from policy_node.agent import AgentConfig, DQNAgent
from policy_node.fleet_side import FleetSide
from policy_node.learner import Learner
from policy_node.loop import WAIT_DECISION, WAIT_NEXT_STATE, WAIT_SIM, CellLoop, OnlineLoop
from policy_node.state import Observation

torch.set_num_threads(2)
SIZE = 32
GRID = HeightmapGrid(Workspace(0.0, SIZE * 0.002, 0.0, SIZE * 0.002, 0.0, 0.4), 0.002)


def scene(seed: int, stamp_ns: int = 0) -> Observation:
    rng = np.random.default_rng(seed)
    color = rng.integers(0, 255, (SIZE, SIZE, 3), dtype=np.uint8)
    depth = np.zeros((SIZE, SIZE), np.float32)
    for _ in range(3):
        r, c = rng.integers(4, SIZE - 4, 2)
        depth[r - 3:r + 3, c - 3:c + 3] = rng.uniform(0.02, 0.05)
    return Observation(color, depth, stamp_ns=stamp_ns)


def config(**overrides) -> AgentConfig:
    values = dict(network="small", num_rotations=4, batch_size=2, precision="fp32", seed=3, epsilon_start=0.5,
                  epsilon_end=0.5)
    values.update(overrides)
    return AgentConfig(**values)


@pytest.mark.parametrize("explore", [0.0, 0.5])
def test_the_batched_decision_equals_the_single_decisions(explore):
    single = DQNAgent(config(epsilon_start=explore, epsilon_end=explore))
    batched = copy.deepcopy(single)
    states = [scene(seed) for seed in range(4)]
    avoids = [(), [(0, 1, 10, 10)], (), [(1, 0, 5, 5), (0, 2, 20, 20)]]
    one_by_one = [single.decide(s, avoid=a) for s, a in zip(states, avoids)]
    together = batched.decide_many(states, avoids)
    assert len(together) == 4 and batched.steps == single.steps == 4
    for a, b in zip(one_by_one, together):
        assert (a.primitive, a.rotation, a.row, a.col, a.explored) == (b.primitive, b.rotation, b.row, b.col, b.explored)
        assert math.isclose(a.q_value, b.q_value, rel_tol=1e-4, abs_tol=1e-6)
        assert math.isclose(a.max_q, b.max_q, rel_tol=1e-4, abs_tol=1e-6)
        torch.testing.assert_close(a.q_maps, b.q_maps, rtol=1e-4, atol=1e-6)


def test_the_batch_in_passes_of_one_state_gives_the_one_pass_q_maps():
    agent = DQNAgent(config())
    x = agent._input([scene(seed) for seed in range(3)])
    with torch.inference_mode():
        whole = agent.net.q_maps_many(x)
        per_state = agent.net.q_maps_many(x, state_per_pass=True)
    assert whole.shape == (3, 2, 4, *x.shape[-2:])
    torch.testing.assert_close(per_state, whole, rtol=1e-5, atol=1e-6)


def test_the_acting_copy_follows_the_trained_net_only_when_synced():
    agent = DQNAgent(config(epsilon_start=0.0, epsilon_end=0.0, batch_size=0))
    agent.start_acting_copy()
    state = scene(1)
    before = agent.q_maps(state).clone()
    with torch.no_grad():
        for p in agent.net.parameters():
            p.add_(0.05)
    torch.testing.assert_close(agent.q_maps(state), before)  # the acting copy has not moved
    agent.sync_acting()
    assert not torch.allclose(agent.q_maps(state), before)


def outcome_for(pending, stamp_ns: int, **fields) -> Outcome:
    x, y, z, yaw = pending.pose
    return Outcome(pending.decision.primitive, True, x=x, y=y, z=z, yaw=yaw, stamp_ns=stamp_ns, **fields)


def test_deferred_decisions_hold_the_step_until_its_s_prime_decision():
    agent = DQNAgent(config(epsilon_start=0.0, epsilon_end=0.0, batch_size=0))
    loop = OnlineLoop(agent, defer_decisions=True)
    cells = [CellLoop(GRID), CellLoop(GRID)]
    for k, cell in enumerate(cells):
        assert loop.on_state(cell, scene(k, 100)) is None and cell.phase == WAIT_DECISION
    waiting = loop.waiting(cells)
    decisions = agent.decide_many([c.wanted for c in waiting], [c.avoid for c in waiting])
    pendings = []
    for cell, decision in zip(waiting, decisions):
        pending, step = loop.decided(cell, decision)
        assert step is None and cell.phase == WAIT_SIM and pending.decision is decision
        loop.sent(cell)
        pendings.append(pending)
    # cell 0 completes: the step waits for the decision on s' and nothing is learnt yet
    loop.on_outcome(cells[0], outcome_for(pendings[0], 200))
    assert cells[0].phase == WAIT_NEXT_STATE
    step = loop.on_state(cells[0], scene(5, 250))
    assert step.next_pending is None and cells[0].awaiting is step and not step.learnt
    assert cells[1].pending is pendings[1]  # the other cell's command is untouched
    [decision] = agent.decide_many([cells[0].wanted], [cells[0].avoid])
    pending, ready = loop.decided(cells[0], decision)
    assert ready is step and step.reuse is decision and step.next_pending is pending
    assert loop.learn(step) is not None and agent.updates == 1
    # a cell forgotten while its step waited hands the step back to be learnt without it
    loop.sent(cells[0])
    loop.on_outcome(cells[0], outcome_for(pending, 300))
    held = loop.on_state(cells[0], scene(6, 350))
    assert cells[0].awaiting is held
    cells[0].forget_command()
    assert cells[0].stranded == [held] and cells[0].awaiting is None


class Recorder:
    def __init__(self):
        self.steps = []

    def __call__(self, cell, step):
        self.steps.append((cell, step))


def completed_steps(loop, count):
    """`count` completed steps of one cell, each with its s' decision."""
    cell, steps = CellLoop(GRID), []
    pending = loop.act(cell, scene(0, 1))
    for k in range(count):
        loop.sent(cell)
        loop.on_outcome(cell, outcome_for(pending, 10 * k + 5))
        step = loop.on_state(cell, scene(k + 1, 10 * k + 6))
        pending = step.next_pending
        steps.append(step)
    return steps


@pytest.mark.parametrize("ratio, updates", [(1.0, 8), (0.25, 2), (0.5, 4), (2.0, 8)])
def test_the_learner_trains_at_the_replay_ratio_and_stores_every_step(ratio, updates):
    loop = OnlineLoop(DQNAgent(config(epsilon_start=0.0, epsilon_end=0.0)))
    steps = completed_steps(loop, 8)
    done = Recorder()
    learner = Learner(loop, ratio, done, max_backlog=100)
    for step in steps:
        learner.submit("cell_0", step)
    learner.close()
    agent = loop.agent
    assert len(done.steps) == 8 and len(agent.memory) == 8
    assert learner.counters.updates == agent.updates == updates
    assert learner.counters.extra_replay_updates == (8 if ratio == 2.0 else 0)
    assert learner.stats()["achieved_updates_per_attempt"] == updates / 8


def test_a_learner_behind_the_cells_stores_without_training_until_it_catches_up():
    loop = OnlineLoop(DQNAgent(config(epsilon_start=0.0, epsilon_end=0.0)))
    steps = completed_steps(loop, 12)
    done = Recorder()
    learner = Learner(loop, 1.0, done, max_backlog=3)
    learner.call_soon(lambda: time.sleep(0.5))  # busy while every step queues up
    for step in steps:
        learner.submit("cell_0", step)
    assert learner.close()
    assert len(done.steps) == 12 and len(loop.agent.memory) == 12
    assert learner.counters.skipped_for_backlog >= 8
    assert learner.counters.updates + learner.counters.skipped_for_backlog == 12


def test_close_says_whether_the_learner_was_still_busy():
    """The fleet's final checkpoint is only taken once the learner thread is done (not under an update)."""
    loop = OnlineLoop(DQNAgent(config(epsilon_start=0.0, epsilon_end=0.0)))
    learner = Learner(loop, 1.0, Recorder(), max_backlog=3)
    learner.call_soon(lambda: time.sleep(1.0))
    assert learner.close(timeout=0.05) is False
    assert learner.close() is True


def test_a_state_older_than_the_command_in_flight_means_the_cell_restarted():
    loop = OnlineLoop(DQNAgent(config(epsilon_start=0.0, epsilon_end=0.0, batch_size=0)))
    cell = CellLoop(GRID)
    pending = loop.act(cell, scene(0, 5_000))
    loop.sent(cell)
    assert not loop.clock_went_back(cell, scene(1, 6_000))
    assert loop.clock_went_back(cell, scene(2, 100))  # a new sim's clock starts again
    fresh = scene(3, 200)
    cell.latest = fresh
    again = loop.outcome_timeout(cell)
    assert again is not None and again.state is fresh and pending is not again


class Stopped(Exception):
    """What a publish raises once a stop has shut the ROS context down."""


def test_a_dispatch_that_raises_in_a_batched_decision_still_hands_the_held_step_to_the_learner(tmp_path):
    """The step held for its s' decision is counted already: if sending the decided command raises (a stop),
    the step still reaches the learner, its replay memory and attempts.csv (the node's ports and guard condition
    are stood in for; FleetSide, the loop, the learner and the run record are the real ones)."""
    agent = DQNAgent(config(epsilon_start=0.0, epsilon_end=0.0, batch_size=0))
    loop = OnlineLoop(agent, defer_decisions=True)
    port = SimpleNamespace(cell=CellLoop(GRID), label="cell_0", last_stats=None, last_loss=None,
                           note_learnt=lambda step: None)
    stopping = []

    def dispatch(port, pending):
        if stopping:
            raise Stopped

    side = FleetSide(SimpleNamespace(create_guard_condition=lambda callback: None), [port], loop, {},
                     run_dir=tmp_path, metrics_block=50, algo_name="", updates_per_attempt=1.0, learner_backlog=10,
                     dispatch=dispatch, publish_metrics=lambda port, step: None, checkpoint_every=lambda: 0,
                     log=lambda text: None)
    cell = port.cell
    loop.on_state(cell, scene(0, 100))
    side.decide_waiting()  # the first command goes out
    loop.sent(cell)
    loop.on_outcome(cell, outcome_for(cell.pending, 200))
    held = loop.on_state(cell, scene(1, 250))
    assert cell.awaiting is held and cell.actions == 1
    stopping.append(True)
    with pytest.raises(Stopped):
        side.decide_waiting()
    side.close(target="")
    assert held.learnt and len(agent.memory) == 1
    with open(tmp_path / "attempts.csv", newline="") as handle:
        assert len(list(csv.DictReader(handle))) == 1


def test_a_fleet_checkpoints_once_every_cell_has_reached_max_attempts(tmp_path):
    """A single cell checkpoints at max_attempts; a fleet does once the last cell's last grasp is learnt, not
    before (one cell done while another still acts is not the end of the run)."""
    agent = DQNAgent(config(epsilon_start=0.0, epsilon_end=0.0, batch_size=0, grasp_only=True))
    loop = OnlineLoop(agent, defer_decisions=True)
    ports = [SimpleNamespace(cell=CellLoop(GRID, max_attempts=1), label=f"cell_{k}", last_stats=None,
                             last_loss=None, note_learnt=lambda step: None) for k in range(2)]
    logs = []
    side = FleetSide(SimpleNamespace(create_guard_condition=lambda callback: None), ports, loop, {},
                     run_dir=tmp_path, metrics_block=50, algo_name="", updates_per_attempt=1.0, learner_backlog=10,
                     dispatch=lambda port, pending: None, publish_metrics=lambda port, step: None,
                     checkpoint_every=lambda: 0, log=logs.append)
    checkpoint = tmp_path / "checkpoints" / "agent.pt"

    def one_grasp(port, seed):
        loop.on_state(port.cell, scene(seed, 10 * seed + 1))
        side.decide_waiting()
        loop.sent(port.cell)
        loop.on_outcome(port.cell, outcome_for(port.cell.pending, 10 * seed + 5))
        step = loop.on_state(port.cell, scene(seed + 1, 10 * seed + 6))
        assert port.cell.finished() and port.cell.awaiting is not step
        side.submit(port, step)
        deadline = time.monotonic() + 60
        while not step.learnt and time.monotonic() < deadline:
            time.sleep(0.01)
        assert step.learnt

    try:
        one_grasp(ports[0], 0)
        time.sleep(0.2)
        assert not checkpoint.exists(), "one cell of two is done: the fleet still runs"
        one_grasp(ports[1], 5)
        deadline = time.monotonic() + 30
        while not checkpoint.exists() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert checkpoint.is_file(), logs
        extra = json.loads(DQNAgent.read_checkpoint(tmp_path / "checkpoints")["extra"])
        assert extra["attempts"] == 2 and set(extra["cells"]) == {"cell_0", "cell_1"}
    finally:
        side.close(target="")


def test_a_new_grid_shape_drops_a_deferred_decision_and_keeps_old_grid_steps_out_of_the_memory():
    """A fleet notes a cell's state and decides on it a moment later, in one batch: metadata naming another grid
    in between makes that state's cells meaningless (a decision on it named a cell outside the new grid). The
    decision is dropped; the held step, whose states are of the old grid, is recorded but not stored: in the
    replay memory beside the new grid's states it would make every later update fail."""
    agent = DQNAgent(config(epsilon_start=0.0, epsilon_end=0.0, batch_size=2, grasp_only=True))
    said = []
    loop = OnlineLoop(agent, defer_decisions=True, log=said.append)
    cell = CellLoop(GRID)
    loop.on_state(cell, scene(0, 1))
    [decision] = agent.decide_many([cell.wanted], [cell.avoid])
    pending, _ = loop.decided(cell, decision)
    loop.sent(cell)
    loop.on_outcome(cell, outcome_for(pending, 5))
    held = loop.on_state(cell, scene(1, 6))
    assert cell.phase == WAIT_DECISION and cell.awaiting is held
    smaller = HeightmapGrid(Workspace(0.0, SIZE * 0.002, 0.0, SIZE * 0.001, 0.0, 0.4), 0.002)  # half the rows
    assert smaller.shape != GRID.shape and loop.new_grid(cell, smaller) is None
    assert loop.waiting([cell]) == [] and cell.stranded == [held]
    assert loop.learn(cell.stranded.pop()) is None and held.learnt and len(agent.memory) == 0
    assert loop.old_grid_steps == 1 and "recorded, not learnt" in said[-1]

    def new_scene(k):
        rng = np.random.default_rng(k)
        depth = np.zeros(smaller.shape, np.float32)
        depth[4:8, 10:14] = 0.03
        return Observation(rng.integers(0, 255, smaller.shape + (3,), dtype=np.uint8), depth, stamp_ns=10 + 10 * k)

    loop.on_state(cell, new_scene(0))
    losses = []
    for k in range(1, 5):  # the new grid's steps are stored and trained on
        [decision] = agent.decide_many([cell.wanted], [cell.avoid])
        pending, step = loop.decided(cell, decision)
        assert smaller.in_grid(pending.decision.row, pending.decision.col)
        if step is not None:
            stats = loop.learn(step)
            losses.append(stats.loss if stats is not None else None)
        loop.sent(cell)
        loop.on_outcome(cell, outcome_for(pending, 10 + 10 * k - 5))
        loop.on_state(cell, new_scene(k))
    assert len(agent.memory) == 3 and agent.updates >= 2
    assert all(loss is None or math.isfinite(loss) for loss in losses)
