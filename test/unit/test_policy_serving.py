"""policy_node.serving, the service's pure core: request checks, the ranking, the outcome filter and the learning
from served candidates (the loop's rules applied to a cell that an external executor drives)."""

import hashlib

import numpy as np
import pytest

from cell_contract.grid import HeightmapGrid, Workspace
from cell_contract.outcome import BUSY_MESSAGE, Outcome
from policy_node.agent import AgentConfig, DQNAgent
from policy_node.actions import action_pose
from policy_node.loop import WAIT_NEXT_STATE, WAIT_STATE, CellLoop, OnlineLoop
from policy_node.serving import (
    MAX_TOP_K, OutcomeFilter, RequestError, ServedLearning, ServedStates, allowed_primitives, check_depth, check_grid,
    check_target, check_top_k, model_label, rank,
)
from policy_node.state import Observation

GRID = HeightmapGrid(Workspace(), 0.014)  # 32 x 32


def state(stamp_ns=1_000_000_000, blocks=((10, 12), (22, 24))):
    depth = np.full(GRID.shape, np.nan, np.float32)
    color = np.full(GRID.shape + (3,), 110, np.uint8)
    for r, c in blocks:
        depth[r - 3:r + 4, c - 3:c + 4] = 0.04
        color[r - 3:r + 4, c - 3:c + 4] = (200, 50, 40)
    return Observation(color, depth, stamp_ns=stamp_ns)


@pytest.fixture(scope="module")
def frozen():
    return DQNAgent(AgentConfig(seed=3, threads=1, learn_threads=1), eval_mode=True)


def test_request_checks_name_what_is_wrong():
    assert allowed_primitives([]) == ("grasp", "push")
    assert allowed_primitives(["push", "grasp", "push"]) == ("grasp", "push")
    with pytest.raises(RequestError, match="unknown primitive.*'throw'"):
        allowed_primitives(["grasp", "throw"])
    assert check_top_k(0) == 1 and check_top_k(MAX_TOP_K) == MAX_TOP_K
    with pytest.raises(RequestError, match="top_k 33"):
        check_top_k(MAX_TOP_K + 1)
    assert check_target("", False, False) == ""
    assert check_target("cube", True, True) == "cube"
    with pytest.raises(RequestError, match="unknown target_shape 'teapot'"):
        check_target("teapot", True, True)
    with pytest.raises(RequestError, match="no target mask channel"):
        check_target("cube", False, False)
    with pytest.raises(RequestError, match="no shape identifier"):
        check_target("cube", True, False)
    with pytest.raises(RequestError, match="metadata describes a 32x36 grid"):
        check_grid(HeightmapGrid(Workspace(0.276, 0.78, -0.224, 0.224), 0.014), (32, 32))
    check_depth(np.array([[np.nan, 0.02]], np.float32))  # NaN: an empty cell
    with pytest.raises(RequestError, match="infinite"):
        check_depth(np.array([[np.inf, 0.02]], np.float32))


def test_a_frozen_ranking_is_greedy_distinct_and_posed_as_commands(frozen):
    s = state()
    ranking = rank(frozen, s, GRID, ("grasp", "push"), 6)
    candidates = ranking.candidates
    assert len(candidates) == 6 and ranking.state is s and ranking.decision_ms > 0
    qs = [c.decision.q_value for c in candidates]
    assert qs == sorted(qs, reverse=True) and not any(c.decision.explored for c in candidates)
    best = frozen.decide(s)  # the first candidate is the decision the policy itself would take
    first = candidates[0].decision
    assert (first.primitive, first.rotation, first.row, first.col) == (best.primitive, best.rotation, best.row, best.col)
    radius = frozen.config.avoid_radius_cells
    for i, c in enumerate(candidates):
        d = c.decision
        assert c.pose == action_pose(GRID, d.rotation, d.row, d.col, s.depth, frozen.config.num_rotations)
        for earlier in candidates[:i]:
            e = earlier.decision
            assert e.primitive != d.primitive or max(abs(e.row - d.row), abs(e.col - d.col)) > radius
    grasps = rank(frozen, s, GRID, ("grasp",), MAX_TOP_K).candidates
    assert grasps and all(c.decision.primitive == "grasp" for c in grasps)
    assert all(s.depth[c.decision.row, c.decision.col] > 0.01 for c in grasps), "grasps on object cells only"
    assert len(grasps) < MAX_TOP_K, "two 7 x 7 blocks hold fewer distinct grasps than that"


def test_the_avoid_list_and_an_empty_choice(frozen):
    s = state()
    best = rank(frozen, s, GRID, ("grasp",), 1).candidates[0].decision
    avoided = rank(frozen, s, GRID, ("grasp",), 1, avoid=[(0, best.rotation, best.row, best.col)]).candidates[0].decision
    assert (avoided.rotation, avoided.row, avoided.col) != (best.rotation, best.row, best.col)
    no_push = DQNAgent(AgentConfig(seed=3, threads=1, grasp_only=True), eval_mode=True)
    assert rank(no_push, s, GRID, ("push",), 3).candidates == ()


def test_a_learning_ranking_explores_first_and_counts_a_decision():
    agent = DQNAgent(AgentConfig(seed=5, threads=1, epsilon_start=1.0, epsilon_end=1.0))
    steps = agent.steps
    candidates = rank(agent, state(), GRID, ("grasp", "push"), 3).candidates
    assert candidates[0].decision.explored and not any(c.decision.explored for c in candidates[1:])
    assert agent.steps == steps + 1


def test_the_outcome_filter_drops_the_other_topics_copy_only():
    outcome = Outcome("grasp", True, x=0.5, y=0.1, stamp_ns=7)
    seen = OutcomeFilter()
    assert seen.first_time(outcome, "diagnostic") and not seen.first_time(outcome, "typed")
    assert seen.first_time(outcome, "typed"), "a third copy is a new outcome"
    rejected = Outcome("grasp", False, "outside", x=0.5, y=0.1, stamp_ns=9)
    assert seen.first_time(rejected, "typed") and seen.first_time(rejected, "typed"), "two rejections, one clock"


def _outcome(candidate, stamp_ns, executed=True, success=True, message=""):
    x, y, z, yaw = candidate.pose
    return Outcome(candidate.decision.primitive, executed, message, success=success, x=x, y=y, z=z, yaw=yaw,
                   stamp_ns=stamp_ns, attempt=1)


def test_served_states_are_matched_by_stamp_and_pose_and_bounded(frozen):
    kept = ServedStates(size=3)
    rankings = [rank(frozen, state(stamp_ns=n), GRID, ("grasp", "push"), 2) for n in (1, 2, 3, 4)]
    for ranking in rankings:
        kept.add(ranking)
    assert list(kept.rankings) == [2, 3, 4]
    chosen = rankings[2].candidates[1]
    pending = kept.match(_outcome(chosen, 10), 3)
    assert pending.state is rankings[2].state and pending.decision is chosen.decision and pending.pose == chosen.pose
    assert kept.match(_outcome(rankings[0].candidates[0], 10), 1) is None, "a state no longer kept"
    newest = kept.match(_outcome(rankings[3].candidates[0], 10), None)
    assert newest.state.stamp_ns == 4, "without a stamp: the newest state with such a candidate"


def test_a_served_candidate_becomes_a_step_like_the_loops_own(frozen):
    learning = DQNAgent(AgentConfig(seed=3, threads=1))
    loop = OnlineLoop(learning, learn_in_loop=False)
    cell = CellLoop(GRID)
    served = ServedLearning(loop, cell)
    s = state(stamp_ns=1_000)
    ranking = rank(learning, s, GRID, ("grasp",), 2)
    served.served.add(ranking)
    assert served.on_state(s) is None and cell.latest is s

    steps, warning = served.on_outcome(_outcome(ranking.candidates[1], 2_000), 1_000)
    assert steps == [] and warning is None and cell.phase == WAIT_NEXT_STATE
    s_next = state(stamp_ns=2_500, blocks=((22, 24),))  # the first block was lifted
    step = served.on_state(s_next)
    assert step.pending.state is s and step.pending.decision is ranking.candidates[1].decision
    assert step.next_state is s_next and step.next_pending is None and cell.phase == WAIT_STATE
    assert step.result.reward == 1.0 and step.result.changed and step.counts_as_attempt
    loop.learn(step)
    assert len(learning.memory) == 1

    # on s': a busy rejection is not learnt, another rejection is (s' = s), nothing is decided
    ranking = rank(learning, s_next, GRID, ("grasp",), 1)
    served.served.add(ranking)
    (candidate,) = ranking.candidates
    steps, warning = served.on_outcome(_outcome(candidate, 3_000, False, False, BUSY_MESSAGE), 2_500)
    assert steps == [] and "busy" in warning and cell.phase == WAIT_STATE and cell.pending is None
    (step,), warning = served.on_outcome(_outcome(candidate, 3_100, False, False, "outside the box"), 2_500)
    assert step.next_state is s_next and step.result.reward == 0.0 and step.next_pending is None
    assert cell.phase == WAIT_STATE and cell.counts["rejected"] == 2

    # an outcome of no served candidate: not learnt
    stray = _outcome(candidate, 3_200)
    stray.x += 0.05
    assert served.on_outcome(stray, 2_500)[0] == [] and served.unmatched == 1

    # the next action's outcome before the last one's s': the last one goes without it
    served.on_outcome(_outcome(candidate, 4_000), 2_500)
    assert cell.phase == WAIT_NEXT_STATE
    (lost,), _ = served.on_outcome(_outcome(candidate, 5_000), 2_500)
    assert lost.next_state is None and cell.counts["lost_states"] == 1 and cell.phase == WAIT_NEXT_STATE
    assert served.state_timeout().next_state is None and cell.phase == WAIT_STATE


def test_the_model_is_named_by_its_file_and_content(tmp_path):
    model = tmp_path / "policy.pt"
    model.write_bytes(b"weights")
    assert model_label(tmp_path) == f"{model} sha256:{hashlib.sha256(b'weights').hexdigest()[:16]}"
    model.write_bytes(b"other weights")
    assert model_label(tmp_path).endswith(hashlib.sha256(b"other weights").hexdigest()[:16])
    assert model_label(None).startswith("fresh")
