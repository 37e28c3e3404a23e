"""`grasp_cell bench --viewer-cost`'s pure part: the alternated order of its legs and the figures it makes of them
(pooled rates per side, their ratio, each pair's ratio, failed legs kept out of the rates and named)."""

import pytest

from grasp_cell.bench.viewer_cost import cost_report, leg_order


def leg(viewer: bool, wall_s: float, grasps: int, actions: int) -> dict:
    return {"viewer": viewer, "wall_s": wall_s, "grasps": grasps, "actions": actions}


def test_legs_alternate_plain_viewed_then_viewed_plain():
    assert leg_order(1) == [False, True]
    assert leg_order(3) == [False, True, True, False, False, True]


def test_report_pools_each_side_and_gives_the_ratio_and_each_pairs_ratio():
    legs = [leg(False, 10.0, 20, 25), leg(True, 20.0, 20, 30), leg(True, 10.0, 10, 10), leg(False, 10.0, 30, 35)]
    report = cost_report(legs)
    assert report["plain"] == {"grasp_attempts_per_s": 2.5, "actions_per_s": 3.0, "legs_timed": 2}
    assert report["viewed"] == {"grasp_attempts_per_s": 1.0, "actions_per_s": 1.333, "legs_timed": 2}
    assert report["viewed_over_plain_grasp_attempts_per_s"]["value"] == 0.4
    assert report["viewed_over_plain_grasp_attempts_per_s"]["reference"] == 1.0
    assert report["viewed_over_plain_actions_per_s"] == pytest.approx(0.444, abs=1e-3)
    # the first pair ran plain first, the second viewed first: each ratio is viewed over plain all the same
    assert report["pair_ratios"] == [{"grasp_attempts_per_s": 0.5, "actions_per_s": 0.6},
                                     {"grasp_attempts_per_s": 0.333, "actions_per_s": 0.286}]
    assert report["errors"] == []


def test_a_failed_leg_is_named_and_left_out_of_the_rates():
    failed = {"viewer": True, "error": "viewed leg: the viewer did not start, so the cell ran without it"}
    report = cost_report([leg(False, 10.0, 20, 20), failed])
    assert report["errors"] == [failed["error"]]
    assert report["viewed"] == {"grasp_attempts_per_s": None, "actions_per_s": None, "legs_timed": 0}
    assert report["viewed_over_plain_grasp_attempts_per_s"]["value"] is None
    assert report["pair_ratios"] == [{"grasp_attempts_per_s": None, "actions_per_s": None}]
