"""Targeted mode of the policy: the +1/-1/0 reward, observations conditioned on the identifier's target
mask (the 5th input channel), the fallbacks, and the node over DDS with an identifier file."""

import math

import numpy as np
import pytest
import torch
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from std_msgs.msg import String

from cell_contract import names
from node_process import node_process, wait_for
from policy_node.agent import AgentConfig, DQNAgent, Transition
from policy_node.rewards import compute_reward, label
from policy_node.shape_identifier import (IdentifierConfig, ShapeSegmenter, TargetConditioner,
                                          effective_target, save_identifier)
from policy_node.state import Observation, batch_inputs, decode_state, encode_state
from ros_probe import RosProbe
from test_policy_node import POLICY_PARAMS, FakeCell, drive

GAMMA = 0.5


@pytest.mark.parametrize("lifted, hit, expected", [(True, True, 1.0), (True, False, -1.0), (False, False, 0.0)])
def test_targeted_grasp_reward(lifted, hit, expected):
    result = compute_reward("grasp", True, success=lifted, changed=lifted, targeted=True, target_hit=hit)
    assert result.reward == expected
    assert result.future == lifted  # a lift changed the scene; a miss that moved nothing has no future term


def test_targeted_labels():
    # the last target lifted: the sim resets the scene, so the label is the bare +1
    last = compute_reward("grasp", True, success=True, changed=True, targeted=True, target_hit=True, scene_reset=True)
    assert label(last.reward, 0.9, GAMMA, last.future) == 1.0
    # a wrong object lifted stays negative even with a good next state (max Q(s') <= 1)
    wrong = compute_reward("grasp", True, success=True, changed=True, targeted=True, target_hit=False)
    assert label(wrong.reward, 1.0, GAMMA, wrong.future) == pytest.approx(-0.5)
    # pushes and rejections are not judged by the target
    assert compute_reward("push", True, success=True, changed=True, targeted=True).reward == 0.5
    assert compute_reward("grasp", False, success=False, changed=False, targeted=True).reward == 0.0
    # without a target the same lift is +1
    assert compute_reward("grasp", True, success=True, changed=True, targeted=False, target_hit=False).reward == 1.0


def test_the_sims_target_wins_over_the_policys_parameter():
    assert effective_target("cube", "") == "cube"
    assert effective_target("cube", "cylinder") == "cylinder"
    assert effective_target("", "novel") == "novel"
    assert effective_target("", "") == ""


class FixedMask:
    """A stand-in identifier that marks a fixed square (or misbehaves on request)."""

    def __init__(self, shape=(32, 32), fail=False):
        self.shape, self.fail, self.calls = shape, fail, []

    def target_mask(self, color, depth, shape):
        self.calls.append(shape)
        if self.fail:
            raise RuntimeError("broken weights")
        mask = np.zeros(self.shape, bool)
        mask[4:9, 4:9] = True
        return mask


def scene(size=32):
    color = np.full((size, size, 3), 100, np.uint8)
    depth = np.zeros((size, size), np.float32)
    depth[4:9, 4:9] = 0.04
    depth[20:26, 20:26] = 0.03
    return Observation(color, depth, stamp_ns=5)


def test_observations_carry_the_target_mask_as_the_fifth_channel():
    identifier = FixedMask()
    conditioner = TargetConditioner(True, identifier)
    obs, problem = conditioner.condition(scene(), "cube")
    assert problem is None and identifier.calls == ["cube"]
    assert obs.mask.sum() == 25 and obs.stamp_ns == 5
    x = batch_inputs([obs], use_target_mask=True)
    assert x.shape == (1, 5, 32, 32)
    np.testing.assert_array_equal(x[0, 4].numpy() > 0.5, obs.mask)
    # the mask survives the replay memory's compression
    np.testing.assert_array_equal(decode_state(encode_state(obs)).mask, obs.mask)
    # one network, any target: the same conditioner asks for whatever the target now is
    conditioner.condition(scene(), "cylinder")
    assert identifier.calls[-1] == "cylinder"


@pytest.mark.parametrize("use_mask, identifier, target, problem", [
    (True, None, "cube", None),  # no identifier: zeros
    (True, FixedMask(), "", None),  # no target: zeros, the identifier is not asked
    (True, FixedMask(fail=True), "cube", "identifier failed"),
    (True, FixedMask(shape=(16, 16)), "cube", "mask for a"),
])
def test_without_a_usable_mask_the_channel_is_zeros_and_the_reason_is_given(use_mask, identifier, target, problem):
    obs, said = TargetConditioner(use_mask, identifier).condition(scene(), target)
    assert obs.mask is not None and not obs.mask.any()
    assert (said is None) if problem is None else (problem in said)


def test_fallback_messages():
    level, text = TargetConditioner(False, None).describe("cube")
    assert level == "warn" and "without an identifier" in text
    level, text = TargetConditioner(True, None).describe("cube")
    assert level == "warn" and "no identifier loaded" in text
    assert TargetConditioner(True, FixedMask()).describe("cube", "id.pt") == (
        "info", "targeted: observations carry the target mask of 'cube' from identifier id.pt")
    obs, _ = TargetConditioner(False, FixedMask()).condition(scene(), "cube")
    assert obs.mask is None, "a 4-channel network gets no mask"


def test_a_five_channel_agent_decides_learns_and_stores_the_mask():
    agent = DQNAgent(AgentConfig(use_target_mask=True, grasp_only=True, batch_size=1, threads=1, learn_threads=1, seed=2))
    assert agent.net.cfg.in_channels == 5
    obs, _ = TargetConditioner(True, FixedMask()).condition(scene(), "cube")
    decision = agent.decide(obs)
    assert decision.primitive == "grasp" and decision.q_maps.shape[0] == 2
    for _ in range(2):
        stats = agent.learn(Transition(obs, decision, 1.0, False))
    assert math.isfinite(stats.loss)
    stored = agent.memory.get([0])[0].state
    np.testing.assert_array_equal(stored.mask, obs.mask)


def set_parameter(probe, name, value):
    """`ros2 param set /policy_node <name> <value>` for a string parameter; returns (successful, reason)."""
    client = probe.node.create_client(SetParameters, "/policy_node/set_parameters")
    assert client.wait_for_service(timeout_sec=30)
    request = SetParameters.Request(parameters=[Parameter(name=name, value=ParameterValue(
        type=ParameterType.PARAMETER_STRING, string_value=value))])
    future = client.call_async(request)
    assert probe.wait_for(future.done, 30)
    result = future.result().results[0]
    return result.successful, result.reason


def test_policy_node_with_an_identifier_makes_5_channel_decisions_and_takes_runtime_targets(tmp_path):
    torch.manual_seed(0)
    identifier_file = save_identifier(tmp_path / "id.pt", ShapeSegmenter(IdentifierConfig(min_blob_cells=1)), {})
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(identifier_file.read_bytes()[:300])
    run_dir = tmp_path / "run"
    log = tmp_path / "policy.log"
    probe = RosProbe("fake_cell_targeted")
    try:
        cell = FakeCell(probe)
        probe.subscribe(names.POLICY_METRICS, DiagnosticArray)
        params = dict(POLICY_PARAMS, run_dir=str(run_dir), max_attempts=4, target_shape="cube",
                      identifier=str(identifier_file))
        with node_process("policy_node.node", params=params, log_path=log) as process:
            drive(probe, cell, 4)
            assert set_parameter(probe, "target_shape", "cylinder") == (True, "")
            ok, reason = set_parameter(probe, "target_shape", "sphere")
            assert not ok and "target_shape must be one of" in reason
            ok, reason = set_parameter(probe, "identifier", str(corrupt))
            assert not ok and "corrupt or truncated" in reason
            assert wait_for(lambda: "'cylinder'" in log.read_text(), 10.0, spin=lambda: probe.spin(0.1))
            # a sim that retargets each scene publishes its target in force: it wins
            target_pub = probe.publisher(names.TARGET_SHAPE, String, latched=True)
            target_pub.publish(String(data="half_cylinder"))
            assert wait_for(lambda: "differs from the sim's 'half_cylinder'" in log.read_text(), 10.0,
                            spin=lambda: probe.spin(0.1))
            probe.spin(1.0)
            assert process.poll() is None, "the node keeps running"
        text = log.read_text()
        assert "identifier loaded from" in text and "observations carry the target mask of 'cube'" in text
        assert "Traceback" not in text
        values = {kv.key: kv.value for kv in probe.messages[names.POLICY_METRICS][-1].status[0].values}
        assert int(values["target_mask_cells"]) >= 0 and values["target_shape"] in ("cube", "cylinder")
        agent, _ = DQNAgent.load(run_dir / "checkpoints")
        assert agent.config.use_target_mask and agent.net.cfg.in_channels == 5
        states = [s.state for s in agent.memory.get(list(range(len(agent.memory))))]
        assert len(states) == 4 and all(s.mask is not None and s.mask.shape == (64, 64) for s in states)

        # a broken identifier file at start: logged, the node still runs, with an all-zero mask channel
        log2 = tmp_path / "policy2.log"
        params = dict(params, run_dir=str(tmp_path / "run2"), identifier=str(corrupt), max_attempts=2)
        with node_process("policy_node.node", params=params, log_path=log2) as process:
            drive(probe, cell, 6)
            probe.spin(1.0)  # let it finish the last transition before it is stopped
            assert process.poll() is None
        text = log2.read_text()
        assert "identifier unusable" in text and "no identifier loaded" in text and "Traceback" not in text
    finally:
        probe.close()
