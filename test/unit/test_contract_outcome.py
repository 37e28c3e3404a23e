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
