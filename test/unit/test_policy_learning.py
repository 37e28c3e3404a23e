"""Learning sanity on tiny synthetic problems: the greedy policy must beat random by a wide margin.

64 x 64 heightmaps keep each run to a few seconds on 2 CPU threads.
"""

import math

import numpy as np
import pytest
import torch

from policy_node.agent import AgentConfig, DQNAgent, Transition
from policy_node.actions import rotation_angle
from policy_node.state import Observation

pytestmark = pytest.mark.slow  # each test trains a learner
torch.set_num_threads(2)
SIZE = 64


def blob_scene(rng, radius=6):
    """One raised red disc on a grey table."""
    color = np.full((SIZE, SIZE, 3), (120, 110, 100), np.uint8)
    depth = np.zeros((SIZE, SIZE), np.float32)
    r, c = rng.integers(radius + 2, SIZE - radius - 2, 2)
    rr, cc = np.mgrid[0:SIZE, 0:SIZE]
    inside = (rr - r) ** 2 + (cc - c) ** 2 <= radius ** 2
    color[inside], depth[inside] = (200, 60, 60), 0.04
    return Observation(color, depth), inside


def bar_scene(rng):
    """One 25 x 7 cell bar at a random pose; a grasp must close across it (within 25 degrees)."""
    color = np.full((SIZE, SIZE, 3), (120, 110, 100), np.uint8)
    depth = np.zeros((SIZE, SIZE), np.float32)
    r, c = rng.integers(20, SIZE - 20, 2)
    axis = rng.uniform(0, math.pi)
    rr, cc = np.mgrid[0:SIZE, 0:SIZE]
    along = (cc - c) * math.cos(axis) + (rr - r) * math.sin(axis)  # col = x, row = y
    across = -(cc - c) * math.sin(axis) + (rr - r) * math.cos(axis)
    inside = (np.abs(along) <= 12) & (np.abs(across) <= 3)
    color[inside], depth[inside] = (60, 160, 60), 0.04
    return Observation(color, depth), inside, axis


def bar_success(rotation, row, col, inside, axis) -> float:
    if not inside[row, col]:
        return 0.0
    off = (rotation_angle(rotation) - (axis + math.pi / 2)) % math.pi  # fingers close across the bar
    return float(min(off, math.pi - off) < math.radians(25))


def config(**overrides) -> AgentConfig:
    base = dict(lr=1e-3, weight_decay=0.0, grasp_only=True, epsilon_start=1.0, epsilon_end=0.1,
                epsilon_decay_steps=60, replay="tail", batch_size=2, tail_length=32, seed=0)
    base.update(overrides)
    return AgentConfig(**base)


def test_greedy_grasps_land_on_the_blob_far_more_often_than_random():
    agent = DQNAgent(config(mask_empty_cells=False))  # the agent must find the blob itself
    rng = np.random.default_rng(0)
    for _ in range(120):
        obs, inside = blob_scene(rng)
        d = agent.decide(obs)
        agent.learn(Transition(obs, d, float(inside[d.row, d.col]), future=False))
    agent.eval_mode = True
    test_rng = np.random.default_rng(1000)
    hits = []
    for _ in range(40):
        obs, inside = blob_scene(test_rng)
        d = agent.decide(obs)
        hits.append(inside[d.row, d.col])
    random_rate = inside.mean()  # a uniformly random cell
    assert random_rate < 0.05
    assert np.mean(hits) >= 0.8, f"greedy hit rate {np.mean(hits):.2f} vs random {random_rate:.3f}"


def test_greedy_grasps_learn_the_orientation_of_a_bar():
    """Rotation handling end to end: success needs the right yaw, which only the rotated Q maps can tell."""
    agent = DQNAgent(config())
    rng = np.random.default_rng(1)
    for _ in range(150):
        obs, inside, axis = bar_scene(rng)
        d = agent.decide(obs)
        agent.learn(Transition(obs, d, bar_success(d.rotation, d.row, d.col, inside, axis), future=False))
    agent.eval_mode = True
    test_rng = np.random.default_rng(2000)
    greedy, random = [], []
    pick = np.random.default_rng(3)
    for _ in range(40):
        obs, inside, axis = bar_scene(test_rng)
        d = agent.decide(obs)
        greedy.append(bar_success(d.rotation, d.row, d.col, inside, axis))
        cells = np.flatnonzero(inside)  # random grasps on object cells, random rotation
        for _ in range(20):
            row, col = np.unravel_index(int(pick.choice(cells)), inside.shape)
            random.append(bar_success(int(pick.integers(16)), row, col, inside, axis))
    assert np.mean(random) < 0.4
    assert np.mean(greedy) >= np.mean(random) + 0.35, f"greedy {np.mean(greedy):.2f} vs random {np.mean(random):.2f}"


@pytest.mark.parametrize("replay", ["uniform", "prioritized", "tail_prioritized"])
def test_every_replay_strategy_trains(replay):
    agent = DQNAgent(config(replay=replay, mask_empty_cells=False))
    rng = np.random.default_rng(4)
    for _ in range(12):
        obs, inside = blob_scene(rng)
        d = agent.decide(obs)
        stats = agent.learn(Transition(obs, d, float(inside[d.row, d.col]), future=False))
    assert stats.replayed == 2 and math.isfinite(stats.replay_loss)
    assert agent.replay_updates == 11 and len(agent.memory) == 12
