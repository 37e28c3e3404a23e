"""Study statistics on synthetic success sequences with known answers."""

import pytest

from grasp_cell.study.stats import attempts_to_reach, run_statistics, strategy_summary


def test_run_statistics_on_a_known_sequence():
    successes = [0.0] * 500 + [1.0] * 500 + [1.0, 0.0] * 250 + [1.0] * 500
    stats = run_statistics(successes, novelty_after=1000)
    assert stats["attempts"] == 2000
    assert stats["overall"] == pytest.approx(1250 / 2000)
    assert stats["after_novelty"] == pytest.approx(750 / 1000)
    assert stats["first_200_after_novelty"] == pytest.approx(0.5)
    assert stats["last_500"] == pytest.approx(1.0)
    assert stats["attempts_to_80"] == 540  # 50-window first reaches 40/50 at attempt 540


def test_attempts_to_reach_none_when_never():
    assert attempts_to_reach([1.0, 0.0] * 100) is None
    assert attempts_to_reach([1.0] * 49) is None
    assert attempts_to_reach([1.0] * 50) == 50


def test_strategy_summary_mean_and_sample_std_over_seeds():
    per_seed = {
        0: run_statistics([1.0] * 80 + [0.0] * 20, 50),
        1: run_statistics([1.0] * 60 + [0.0] * 40, 50),
    }
    summary = strategy_summary(per_seed)
    assert summary["overall_mean"] == pytest.approx(0.7)
    assert summary["overall_std"] == pytest.approx(0.1414213, rel=1e-5)
    assert summary["after_novelty_mean"] == pytest.approx((30 / 50 + 10 / 50) / 2)
    assert summary["seeds"] == [0, 1]
    assert summary["attempts_to_80"] == 50.0
