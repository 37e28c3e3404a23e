"""Targeted learning that sees shape: hindsight relabelling in the online loop (a lift of another shape is
stored as a success for that shape, its state conditioned on it), the conditioning input it relies on, and
the depth-only identifier that colour cannot sway."""

import numpy as np
import pytest
import torch

from cell_contract.grid import HeightmapGrid, Workspace
from cell_contract.outcome import Outcome
from policy_node.agent import AgentConfig, DQNAgent, Transition
from policy_node.loop import CellLoop, OnlineLoop, hindsight_transition
from policy_node.shape_identifier import (IdentifierConfig, ShapeIdentifier, ShapeSegmenter, TargetConditioner,
                                          load_identifier, save_identifier)
from policy_node.state import Observation, batch_inputs

torch.set_num_threads(1)
SIZE = 32
GRID = HeightmapGrid(Workspace(0.0, SIZE * 0.002, 0.0, SIZE * 0.002, 0.0, 0.4), 0.002)
# where each shape lies in the scene below (what a perfect identifier marks)
REGIONS = {"cube": (slice(4, 10), slice(4, 10)), "cylinder": (slice(20, 27), slice(20, 27))}


class RegionIdentifier:
    """Marks the cells of the named shape in the fixed scene below, as a perfect identifier would."""

    def __init__(self):
        self.calls = []

    def target_mask(self, color, depth, shape):
        self.calls.append(shape)
        mask = np.zeros(depth.shape, bool)
        if shape in REGIONS:
            mask[REGIONS[shape]] = True
        return mask


def scene(stamp_ns=10):
    color = np.full((SIZE, SIZE, 3), 100, np.uint8)
    depth = np.zeros((SIZE, SIZE), np.float32)
    for region in REGIONS.values():
        depth[region] = 0.04
    return Observation(color, depth, stamp_ns=stamp_ns)


def targeted_loop(hindsight=True):
    identifier = RegionIdentifier()
    conditioner = TargetConditioner(True, identifier)
    agent = DQNAgent(AgentConfig(network="small", num_rotations=4, use_target_mask=True, grasp_only=True, batch_size=0,
                                 epsilon_start=0.0, epsilon_end=0.0, threads=1, learn_threads=1, seed=3))
    loop = OnlineLoop(agent, relabel=conditioner.relabel if hindsight else None)
    return loop, conditioner, identifier


def grasp_step(loop, conditioner, target, success=True, lifted=""):
    """One grasp decided on the scene conditioned on `target`, its outcome and s'."""
    cell = CellLoop(GRID)
    state, _ = conditioner.condition(scene(10), target)
    pending = loop.on_state(cell, state, target)
    loop.sent(cell)
    x, y, z, yaw = pending.pose
    outcome = Outcome("grasp", True, success=success, x=x, y=y, z=z, yaw=yaw, stamp_ns=20, object_shape=lifted,
                      target_shape=target, target_hit=success and lifted == target)
    loop.on_outcome(cell, outcome, target)
    next_state, _ = conditioner.condition(Observation(state.color, np.zeros_like(state.depth), stamp_ns=30), target)
    return loop.on_state(cell, next_state, target)


def test_a_wrong_shape_lift_becomes_a_correctly_labelled_positive_for_its_own_shape():
    loop, conditioner, identifier = targeted_loop()
    step = grasp_step(loop, conditioner, "cube", lifted="cylinder")
    assert step.result.reward == loop.reward_config.wrong_object_reward and not step.target_hit
    loop.learn(step)
    memory = loop.agent.memory
    assert len(memory) == 2 and loop.hindsight_stored == 1 and loop.agent.updates == 1  # no extra update
    original, relabelled = memory.get([0, 1])
    # the experience as it happened: the cube's mask, -1
    assert original.reward == -1.0 and original.state.mask[REGIONS["cube"]].all()
    # and beside it, for the shape that was lifted: the cylinder's mask, +1, no future (its episode ended)
    assert relabelled.reward == loop.reward_config.target_reward == 1.0
    assert relabelled.label == 1.0 and not relabelled.future
    assert relabelled.state.mask[REGIONS["cylinder"]].all() and not relabelled.state.mask[REGIONS["cube"]].any()
    assert relabelled.state.mask.sum() == original.state.mask.sum() + 13  # 7 x 7 against 6 x 6 cells
    d = step.pending.decision
    assert (relabelled.primitive, relabelled.rotation, relabelled.row, relabelled.col) == (
        original.primitive, d.rotation, d.row, d.col)
    np.testing.assert_array_equal(relabelled.state.depth, original.state.depth)
    assert identifier.calls[-1] == "cylinder"
    # the network sees the difference: the 5th input channel
    x = batch_inputs([original.state, relabelled.state], use_target_mask=True)
    assert x.shape == (2, 5, SIZE, SIZE) and not torch.equal(x[0, 4], x[1, 4])
    torch.testing.assert_close(x[0, :4], x[1, :4])
    # replay learns from it like any other experience
    loop.agent.config.batch_size = 2
    assert np.isfinite(loop.agent.learn(Transition(original.state, d, 1.0, False)).replay_loss)


@pytest.mark.parametrize("target, success, lifted", [
    ("cube", True, "cube"),  # the target itself: nothing to relabel
    ("cube", False, ""),  # nothing lifted
    ("cube", True, "novel"),  # a held-out piece is no target anyone names
    ("cube", True, ""),  # the sim did not name the object
])
def test_only_a_lift_of_another_named_shape_is_relabelled(target, success, lifted):
    loop, conditioner, _ = targeted_loop()
    step = grasp_step(loop, conditioner, target, success, lifted)
    loop.learn(step)
    assert len(loop.agent.memory) == 1 and loop.hindsight_stored == 0
    assert hindsight_transition(step, conditioner.relabel) is None


def test_without_relabel_or_without_a_target_nothing_is_added():
    loop, conditioner, _ = targeted_loop(hindsight=False)
    step = grasp_step(loop, conditioner, "cube", lifted="cylinder")
    loop.learn(step)
    assert len(loop.agent.memory) == 1
    # untargeted: the conditioner has no target, so there is no mask to remake
    assert TargetConditioner(True, RegionIdentifier()).relabel(scene(), "") is None
    assert TargetConditioner(False, RegionIdentifier()).relabel(scene(), "cube") is None  # 4-channel network
    assert TargetConditioner(True, None).relabel(scene(), "cube") is None


def test_eval_mode_stores_nothing():
    loop, conditioner, _ = targeted_loop()
    loop.agent.eval_mode = True
    loop.learn(grasp_step(loop, conditioner, "cube", lifted="cylinder"))
    assert len(loop.agent.memory) == 0


def test_a_depth_only_identifier_ignores_colour_and_keeps_its_inputs_in_the_file(tmp_path):
    torch.manual_seed(0)
    model = ShapeSegmenter(IdentifierConfig(inputs="depth"))
    assert model.stem.in_channels == 1
    identifier = ShapeIdentifier(model)
    obs = scene()
    recoloured = np.random.default_rng(1).integers(0, 256, obs.color.shape, dtype=np.uint8)
    torch.testing.assert_close(identifier.logits(obs.color, obs.depth), identifier.logits(recoloured, obs.depth))
    moved = obs.depth.copy()
    moved[REGIONS["cube"]] = 0.0
    assert not torch.equal(identifier.logits(obs.color, obs.depth), identifier.logits(obs.color, moved))
    loaded = load_identifier(save_identifier(tmp_path / "depth.pt", identifier))
    assert loaded.config.inputs == "depth"
    torch.testing.assert_close(loaded.logits(recoloured, obs.depth), identifier.logits(obs.color, obs.depth))
    # the colour-and-depth network does see colour
    both = ShapeIdentifier(ShapeSegmenter(IdentifierConfig()))
    assert not torch.equal(both.logits(obs.color, obs.depth), both.logits(recoloured, obs.depth))
    with pytest.raises(ValueError, match="inputs"):
        IdentifierConfig(inputs="hue")
