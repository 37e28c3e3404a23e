"""Rewards, change detection and the DQN label."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from policy_node.rewards import RewardConfig, change_detected, changed_cells, compute_reward, label

SHAPE = (224, 224)


def moved(cells: int, by: float, base=None) -> tuple[np.ndarray, np.ndarray]:
    before = np.zeros(SHAPE, np.float32) if base is None else base.copy()
    after = before.copy()
    after.reshape(-1)[:cells] += by
    return before, after


def test_change_needs_more_than_300_cells_above_1_cm():
    assert not change_detected(*moved(300, 0.02))
    assert change_detected(*moved(301, 0.02))
    assert not change_detected(*moved(5000, 0.009))  # below the height threshold
    assert change_detected(*moved(5000, -0.05))  # an object removed counts as well
    assert changed_cells(*moved(301, 0.02)) == 301


def test_change_detection_is_nan_safe():
    before, after = moved(400, 0.03)
    before.reshape(-1)[:150] = np.nan  # empty in s: not counted
    assert changed_cells(before, after) == 250 and not change_detected(before, after)
    after[:] = np.nan  # a blind frame changes nothing
    assert changed_cells(before, after) == 0
    with pytest.raises(ValueError):
        change_detected(np.zeros((4, 4)), np.zeros((4, 5)))


def test_change_ignores_outlier_jumps():
    assert not change_detected(*moved(1000, 0.5))  # > 0.3 m: sensor junk
    assert change_detected(*moved(1000, 0.5), RewardConfig(change_outlier_m=1.0))


def test_change_thresholds_come_from_the_config():
    # 5 mm on more than 10 cells: a move that the defaults (1 cm on more than 300 cells) would ignore
    cfg = RewardConfig(change_height_m=0.005, change_min_cells=10)
    assert changed_cells(*moved(11, 0.007), cfg) == 11 and change_detected(*moved(11, 0.007), cfg)
    assert not change_detected(*moved(10, 0.007), cfg)  # more than 10, not 10
    assert changed_cells(*moved(400, 0.004), cfg) == 0
    assert not change_detected(*moved(11, 0.007)) and changed_cells(*moved(11, 0.007)) == 0


def test_reward_values_come_from_the_config():
    cfg = RewardConfig(grasp_reward=2.0, push_reward=0.25, target_reward=3.0, wrong_object_reward=-0.5)
    assert compute_reward("grasp", True, success=True, changed=True, cfg=cfg).reward == 2.0
    assert compute_reward("push", True, success=True, changed=True, cfg=cfg).reward == 0.25
    assert compute_reward("grasp", True, True, True, targeted=True, target_hit=True, cfg=cfg).reward == 3.0
    assert compute_reward("grasp", True, True, True, targeted=True, target_hit=False, cfg=cfg).reward == -0.5
    assert compute_reward("grasp", True, success=False, changed=True, cfg=cfg).reward == 0.0


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 1000), st.floats(-0.2, 0.2, allow_nan=False))
def test_change_count_property(cells, by):
    before, after = moved(cells, by)
    expected = cells if abs(np.float32(by)) > 0.01 else 0
    assert changed_cells(before, after) == expected
    assert change_detected(before, after) == (expected > 300)
    assert changed_cells(after, before) == expected  # symmetric


def test_untargeted_rewards():
    grasp = compute_reward("grasp", executed=True, success=True, changed=False)
    assert grasp.reward == 1.0 and grasp.changed and grasp.future  # a lift is a change
    fail = compute_reward("grasp", executed=True, success=False, changed=False)
    assert fail.reward == 0.0 and not fail.future
    push = compute_reward("push", executed=True, success=True, changed=True)
    assert push.reward == 0.5 and push.future
    idle = compute_reward("push", executed=True, success=False, changed=False)
    assert idle.reward == 0.0 and not idle.future
    rejected = compute_reward("grasp", executed=False, success=False, changed=True)
    assert rejected.reward == 0.0 and not rejected.future
    with pytest.raises(ValueError):
        compute_reward("poke", True, True, True)


def test_targeted_rewards():
    hit = compute_reward("grasp", True, success=True, changed=True, targeted=True, target_hit=True)
    miss = compute_reward("grasp", True, success=True, changed=True, targeted=True, target_hit=False)
    nothing = compute_reward("grasp", True, success=False, changed=False, targeted=True)
    assert (hit.reward, miss.reward, nothing.reward) == (1.0, -1.0, 0.0)
    assert compute_reward("push", True, False, True, targeted=True).reward == 0.5


def test_scene_reset_drops_the_future_term():
    r = compute_reward("grasp", True, success=True, changed=True, scene_reset=True)
    assert r.reward == 1.0 and not r.future


def test_label():
    assert label(1.0, 0.8, 0.5, future=True) == pytest.approx(1.4)
    assert label(0.5, 0.8, 0.5, future=False) == 0.5
    assert label(0.0, math.nan, 0.5, future=False) == 0.0  # no future: max Q(s') unused
    with pytest.raises(ValueError):
        label(1.0, math.inf, 0.5, future=True)
