"""The outcome contract: values round-trip, and keys added later are optional on reading."""

import pytest

from cell_contract.outcome import ALL_OUTCOME_KEYS, OUTCOME_KEYS, Outcome, outcome_from_values


def test_values_round_trip_with_every_key():
    outcome = Outcome("grasp", True, attempt=3, success=True, object_id=7, object_shape="cube", target_shape="cube",
                      target_hit=True, objects_remaining=4, x=0.5, y=0.0, z=0.02, yaw=1.0, lifted_shapes="cube,novel",
                      double_lift=True, objects_removed=2, scene_objects=10, reset_reason="cleared")
    values = outcome.to_values()
    assert tuple(values) == ALL_OUTCOME_KEYS
    assert outcome_from_values("grasp", True, "", values) == outcome


def test_an_outcome_from_before_lifted_shapes_still_parses():
    values = {k: v for k, v in Outcome("grasp", True, success=True, object_shape="cube").to_values().items()
              if k in OUTCOME_KEYS}
    old = outcome_from_values("grasp", True, "", values)
    assert old.lifted_shapes == "" and not old.double_lift and old.reset_reason == ""
    assert old.objects_removed == 0 and old.scene_objects == 0
    with pytest.raises(ValueError, match="lacks keys"):
        outcome_from_values("grasp", True, "", {k: v for k, v in values.items() if k != "success"})


def test_the_typed_outcome_carries_every_value_and_the_command_stamp():
    import math

    from cell_contract.outcome import from_action_outcome, to_action_outcome

    outcome = Outcome("grasp", True, "executed", attempt=4, success=True, object_id=2, object_shape="cube",
                      target_shape="cube", target_hit=True, objects_remaining=3, scene_reset=False, x=0.41, y=-0.05,
                      z=0.03, yaw=-2.5, lifted_shapes="cube,bar", double_lift=True, objects_removed=2, scene_objects=5,
                      reset_reason="", stamp_ns=12_345_678_901)
    msg = to_action_outcome(outcome, command_stamp_ns=11_000_000_123)
    assert list(msg.lifted_shapes) == ["cube", "bar"] and msg.header.frame_id == msg.command.header.frame_id == "world"
    back, command_stamp = from_action_outcome(msg)
    assert command_stamp == 11_000_000_123 and back.stamp_ns == outcome.stamp_ns
    assert math.isclose(back.yaw, outcome.yaw, abs_tol=1e-9)
    back.yaw = outcome.yaw
    assert back == outcome
    rejected, _ = from_action_outcome(to_action_outcome(Outcome("push", False, "outside", x=0.3, y=0.0, z=0.0)))
    assert not rejected.executed and rejected.message == "outside"
    assert rejected.yaw == 0.0  # an outcome without a yaw travels with the identity orientation


@pytest.mark.parametrize("change, reason", [
    (lambda m: setattr(m, "primitive", "throw"), "neither grasp nor push"),
    (lambda m: setattr(m.command.pose.position, "x", float("nan")), "not finite"),
])
def test_a_typed_outcome_that_names_no_action_is_refused(change, reason):
    from cell_contract.outcome import from_action_outcome, to_action_outcome

    msg = to_action_outcome(Outcome("grasp", True, x=0.4, y=0.0, z=0.0, yaw=0.0))
    change(msg)
    with pytest.raises(ValueError, match=reason):
        from_action_outcome(msg)
