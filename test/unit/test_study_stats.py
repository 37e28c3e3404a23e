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


# --- study v2: intervals, paired differences, probe metrics ---------------------------------------------------

import math  # noqa: E402

import numpy as np  # noqa: E402

from grasp_cell.intervals import mean_ci, paired_difference, student_t_cdf, student_t_quantile  # noqa: E402
from grasp_cell.study.stats import curve_recovery_attempts, forgetting, recovery_attempts, window_mean  # noqa: E402


@pytest.mark.parametrize("df, quantile", [(1, 12.706205), (2, 4.302653), (4, 2.776445), (9, 2.262157),
                                          (30, 2.042272), (200, 1.971896)])
def test_student_t_quantile_matches_the_tables(df, quantile):
    assert student_t_quantile(0.975, df) == pytest.approx(quantile, abs=2e-5)
    assert student_t_cdf(quantile, df) == pytest.approx(0.975, abs=1e-7)
    assert student_t_quantile(0.025, df) == pytest.approx(-quantile, abs=2e-5)


def test_mean_ci_by_hand():
    values = [0.90, 0.92, 0.94, 0.96, 0.98]  # mean 0.94, s = 0.0316228
    result = mean_ci(values)
    half = 2.776445 * 0.0316228 / math.sqrt(5)
    assert result["mean"] == pytest.approx(0.94)
    assert result["ci95"] == pytest.approx([0.94 - half, 0.94 + half], abs=1e-6)
    assert result["n"] == 5


@pytest.mark.parametrize("level, quantile", [(0.90, 2.131847), (0.99, 4.604095)])  # t(0.95, 4), t(0.995, 4)
def test_mean_ci_and_paired_difference_at_other_levels_by_hand(level, quantile):
    values = [0.90, 0.92, 0.94, 0.96, 0.98]  # mean 0.94, s = 0.0316228; at 95 % the quantile would be 2.776445
    half = quantile * 0.0316228 / math.sqrt(5)
    assert mean_ci(values, level)["ci95"] == pytest.approx([0.94 - half, 0.94 + half], abs=1e-6)
    paired = paired_difference(dict(enumerate(values)), dict.fromkeys(range(5), 0.0), level)
    assert paired["ci95"] == pytest.approx([0.94 - half, 0.94 + half], abs=1e-6)


def test_mean_ci_leaves_out_missing_values_and_gives_no_interval_below_two():
    assert mean_ci([0.5, None, float("nan")]) == {"mean": 0.5, "ci95": None, "n": 1}
    assert mean_ci([]) == {"mean": None, "ci95": None, "n": 0}
    assert mean_ci([0.7, 0.7, 0.7])["ci95"] == pytest.approx([0.7, 0.7])


def test_mean_ci_covers_the_true_mean_95_percent_of_the_time():
    rng = np.random.default_rng(1)
    covered = 0
    trials = 2000
    for _ in range(trials):
        lo, hi = mean_ci(rng.normal(0.8, 0.03, size=5))["ci95"]
        covered += lo <= 0.8 <= hi
    assert 0.93 <= covered / trials <= 0.97  # binomial sd of the rate is 0.005


def test_paired_difference_removes_the_shared_seed_effect():
    # each seed's scenes shift both strategies alike (+-10 points); a differs from b by 1 point +- 0.1
    seed_effect = {0: 0.1, 1: -0.1, 2: 0.05, 3: -0.05, 4: 0.0}
    a = {s: 0.80 + e + 0.01 + 0.001 * (s - 2) for s, e in seed_effect.items()}
    b = {s: 0.80 + e for s, e in seed_effect.items()}
    paired = paired_difference(a, b)
    assert paired["mean"] == pytest.approx(0.01)
    assert paired["ci95"][0] > 0.0 and paired["ci95"][1] < 0.02  # paired: clearly positive
    unpaired_a, unpaired_b = mean_ci(a.values()), mean_ci(b.values())
    assert unpaired_a["ci95"][0] < unpaired_b["mean"]  # unpaired intervals overlap: the pairing is what shows it
    assert paired["seeds"] == [0, 1, 2, 3, 4]


def test_paired_difference_uses_only_the_seeds_both_have():
    paired = paired_difference({0: 0.9, 1: 0.8, 2: 0.7}, {0: 0.8, 1: 0.8, 3: 0.1})
    assert paired["seeds"] == [0, 1] and paired["mean"] == pytest.approx(0.05)
    # a metric undefined on a seed (None or NaN) takes that seed out of the pair and of its seed list
    paired = paired_difference({0: 0.9, 1: float("nan"), 2: 0.7}, {0: 0.8, 1: 0.8, 2: None})
    assert paired["seeds"] == [0] and paired["n"] == 1 and paired["mean"] == pytest.approx(0.1)


def test_window_mean():
    successes = [0.0] * 1000 + [1.0] * 200 + [0.0] * 800
    assert window_mean(successes, 1000) == pytest.approx(0.2)
    assert window_mean(successes, 1000, 1200) == pytest.approx(1.0)
    assert window_mean(successes, 2000) is None


def test_forgetting_is_best_pre_shift_probe_minus_the_last():
    pre = {0: 0.1, 250: 0.6, 500: 0.9, 750: 0.8, 1000: 0.85, 1500: 0.5, 2000: 0.4}
    assert forgetting(pre, 1000, 2000) == pytest.approx(0.5)
    assert forgetting({0: 0.2, 1000: 0.5, 2000: 0.7}, 1000, 2000) == pytest.approx(-0.2)  # it got better
    assert forgetting({0: 0.2, 1000: 0.5}, 1000, 2000) is None  # no final probe yet


def test_recovery_attempts_first_probe_at_90_percent_of_the_final_value():
    post = {0: 0.0, 1000: 0.2, 1050: 0.5, 1100: 0.7, 1150: 0.85, 1250: 0.88, 1500: 0.9, 1750: 0.95, 2000: 0.85}
    # final = mean(1750, 2000) = 0.9; 90 % of it = 0.81: first reached at 1150
    assert recovery_attempts(post, 1000, (1750, 2000)) == 150
    # the last probe alone: 0.85 * 0.9 = 0.765, first reached at 1150 too; at 0.9 * 0.5 nothing to recover
    assert recovery_attempts(post, 1000) == 150
    assert recovery_attempts({1000: 0.5, 2000: 0.5}, 1000) == 0
    assert recovery_attempts({1000: 0.5, 1500: None, 2000: None}, 1000) is None


def test_curve_recovery_attempts():
    after = [0.0] * 100 + [1.0] * 900
    successes = [1.0] * 1000 + after
    # final (last 250) = 1.0; the last-50 mean reaches 0.9 when 45 of the last 50 are 1: attempt 145 after the shift
    assert curve_recovery_attempts(successes, 1000) == 145
    assert curve_recovery_attempts([1.0] * 1100, 1000) is None  # too few post-shift attempts


def _fake_run(run, successes, probes):
    """A finished run's files as the driver writes them, from known per-attempt successes and probe values."""
    from cell_contract.files import atomic_write_csv, atomic_write_json
    from grasp_cell.study.driver import run_statistics

    run.run_dir.mkdir(parents=True)
    rows = [{"segment": 1, "primitive": "grasp", "executed": "1", "success": "true" if s else "false",
             "target_hit": "false"} for s in successes]
    atomic_write_csv(run.run_dir / "outcomes.csv", ("segment", "primitive", "executed", "success", "target_hit"), rows)
    atomic_write_json(run.run_dir / "summary.json", {
        "protocol": run.shift.name, "agent": run.agent, "seed": run.seed,
        "statistics": run_statistics(run, successes, probes), "train_wall_s": 10.0, "probe_wall_s": 5.0,
        "probes": {task: {str(k): v for k, v in values.items()} for task, values in probes.items()}})


def test_study_summary_on_synthetic_runs(tmp_path):
    """Five seeds, tail 2 points above prioritized on every seed after the shift: the paired interval says so."""
    from grasp_cell.study.driver import study_runs
    from grasp_cell.study.protocol import parse_protocol
    from grasp_cell.study.summary import write_study_summary

    protocol = parse_protocol({
        "schema": 2, "attempts": 2000, "shift_after": 1000, "seeds": [0, 1, 2, 3, 4],
        "strategies": ["tail", "prioritized"], "floors": ["random"], "oracle": True,
        "probe_points": [0, 500, 1000, 1500, 2000], "probe_attempts": 20, "probe_seeds": {"pre": 990001, "post": 990002},
        "protocols": {"novelty": {"metric": "success", "pre": {"object_set": "train"}, "post": {"object_set": "novel"}}}})
    runs = study_runs(protocol, tmp_path / "runs")
    rng = np.random.default_rng(0)
    level = {"tail": 0.90, "prioritized": 0.88, "random": 0.70, "oracle": 0.95}
    for run in runs:
        seed_effect = 0.02 * (run.seed - 2)
        p = level[run.agent] + seed_effect
        n = 2000 if run.learner else 1000
        successes = list((rng.random(n) < p).astype(float))
        if run.learner:  # after the shift: exactly p - 0.2 in the first 200 (failures first), then exactly p
            k, dip = round(p * 50), round((p - 0.2) * 50)
            successes[1000:] = ([0.0] * (50 - dip) + [1.0] * dip) * 4 + ([1.0] * k + [0.0] * (50 - k)) * 16
        # the post-shift task's probe before the shift is high: recovery counts only probes after the shift
        probes = {"pre": {0: 0.1, 500: 0.8, 1000: 0.9, 1500: 0.7, 2000: 0.6 + seed_effect},
                  "post": {0: 0.1, 500: 0.95, 1000: 0.4, 1500: 0.9, 2000: 0.9}} if run.learner else \
            {"pre": {-1: 0.5}, "post": {-1: 0.6}}
        _fake_run(run, successes, probes)
    summary = write_study_summary(protocol, runs, tmp_path / "results")
    p = summary["protocols"]["novelty"]
    tail = p["strategies"]["tail"]
    assert [s["seed"] for s in tail["per_seed"]] == [0, 1, 2, 3, 4]
    after_shift = [0.90 + 0.02 * (seed - 2) - 0.04 for seed in range(5)]  # 200 at p - 0.2, 800 at p
    assert [s["after_shift"] for s in tail["per_seed"]] == pytest.approx(after_shift)
    assert tail["after_shift"]["mean"] == pytest.approx(0.86)
    half = 2.7764451 * np.std(after_shift, ddof=1) / np.sqrt(5)  # t(0.975, 4 df): an interval over the 5 seeds
    assert tail["after_shift"]["ci95"] == pytest.approx([0.86 - half, 0.86 + half])
    assert tail["first200_after_shift"]["mean"] == pytest.approx(0.70)
    assert [s["first200_after_shift"] for s in tail["per_seed"]] == pytest.approx([0.66, 0.68, 0.70, 0.72, 0.74])
    assert tail["forgetting"]["mean"] == pytest.approx(0.3)  # 0.9 best before, 0.6 at the end (seed effects cancel)
    assert tail["recovery_attempts"]["mean"] == 500  # 0.9 * 0.9 = 0.81: first reached at 1500
    assert tail["probes"]["pre"][1]["attempt"] == 500 and tail["probes"]["pre"][1]["mean"] == pytest.approx(0.8)
    pair = p["pairs"]["tail-prioritized"]["after_shift"]
    assert pair["mean"] == pytest.approx(0.02) and pair["ci95"] == pytest.approx([0.02, 0.02])
    pair = p["pairs"]["tail-prioritized"]["first200_after_shift"]
    assert pair["mean"] == pytest.approx(0.02) and pair["ci95"] == pytest.approx([0.02, 0.02])
    assert p["floors"]["random"]["after_shift"]["n"] == 5 and p["floors"]["heuristic"]["after_shift"]["n"] == 0
    assert p["oracle"]["after_shift"]["mean"] == pytest.approx(0.95, abs=0.02)
    assert p["oracle"]["probe_post_final"]["mean"] == pytest.approx(0.6)
    text = (tmp_path / "results" / "summary.md").read_text()
    assert "| tail | 5 |" in text and "Level (best learner within 5 points of the oracle" in text
    assert (tmp_path / "results" / "probes_novelty.png").stat().st_size > 0


def test_a_subset_of_agents_keeps_the_full_protocols_order(tmp_path):
    """`--agents prioritized uniform` runs prioritized's seeds first, then uniform's (the full protocol's tiers),
    not the two seed by seed together as a protocol tiered on its own would."""
    from grasp_cell.study.driver import selected_runs
    from grasp_cell.study.protocol import parse_protocol, subset

    full = parse_protocol({
        "schema": 2, "attempts": 2000, "shift_after": 1000, "seeds": [0, 1, 2],
        "strategies": ["tail", "prioritized", "tail_prioritized", "uniform"], "floors": ["random"], "oracle": False,
        "probe_points": [0, 1000, 2000], "probe_attempts": 20, "probe_seeds": {"pre": 990001, "post": 990002},
        "protocols": {"novelty": {"metric": "success", "pre": {"object_set": "train"}, "post": {"object_set": "novel"}}}})
    part = subset(full, agents=["prioritized", "uniform"], seeds=[0, 2])
    order = [(run.agent, run.seed) for run in selected_runs(full, part, tmp_path)]
    assert order == [("prioritized", 0), ("prioritized", 2), ("uniform", 0), ("uniform", 2)]


def test_only_executed_grasps_are_scored_up_to_the_limit():
    """Pushes and rejected grasps are actions, not attempts: they are kept as rows but never scored, and the
    limit counts executed grasps only."""
    from grasp_cell.study.driver import scored

    def row(primitive, executed, hit):
        return {"primitive": primitive, "executed": executed, "success": hit, "target_hit": "false"}

    rows = [row("push", "1", "false"), row("grasp", "1", "true"), row("grasp", "0", "true"), row("push", "1", "true"),
            row("grasp", "1", "false"), row("grasp", "1", "true"), row("grasp", "1", "true")]
    kept, scores = scored(rows, "success")
    assert scores == [1.0, 0.0, 1.0, 1.0] and kept == rows
    kept, scores = scored(rows, "success", limit=2)
    assert scores == [1.0, 0.0] and kept == rows[:5]
    assert scored(rows, "target_hit")[1] == [0.0] * 4


def test_a_summary_left_by_another_protocol_is_not_a_finished_run(tmp_path):
    """A run directory reused under a protocol with other attempts (or holding another run's summary) is not
    counted as finished: it is run again and kept out of the statistics."""
    from cell_contract.files import atomic_write_json
    from grasp_cell.study.driver import study_runs
    from grasp_cell.study.protocol import parse_protocol

    protocol = parse_protocol({
        "schema": 2, "attempts": 2000, "shift_after": 1000, "seeds": [0], "strategies": ["tail"], "floors": ["random"],
        "oracle": False, "probe_points": [0, 1000, 2000], "probe_attempts": 20,
        "probe_seeds": {"pre": 990001, "post": 990002},
        "protocols": {"novelty": {"metric": "success", "pre": {"object_set": "train"}, "post": {"object_set": "novel"}}}})
    learner, floor = study_runs(protocol, tmp_path)
    for run, attempts in ((learner, 2000), (floor, 1000)):
        run.run_dir.mkdir(parents=True)
        summary = {"protocol": "novelty", "agent": run.agent, "seed": 0, "statistics": {"attempts": attempts}}
        atomic_write_json(run.run_dir / "summary.json", summary)
        assert run.finished()
        atomic_write_json(run.run_dir / "summary.json", dict(summary, statistics={"attempts": attempts // 2}))
        assert not run.finished()
        atomic_write_json(run.run_dir / "summary.json", dict(summary, seed=1))
        assert not run.finished()
        for broken in ([], dict(summary, statistics=None)):  # not a run's summary at all
            atomic_write_json(run.run_dir / "summary.json", broken)
            assert not run.finished()

    # a stale run directory does not hide the finished copy committed under the results tree
    [published] = [r for r in study_runs(protocol, tmp_path, tmp_path / "results") if r.learner]
    copy = tmp_path / "results" / "runs" / "novelty" / published.name
    copy.mkdir(parents=True)
    good = {"protocol": "novelty", "agent": "tail", "seed": 0, "statistics": {"attempts": 2000}}
    atomic_write_json(copy / "summary.json", good)
    assert published.run_dir == learner.run_dir and not learner.finished()  # the stale one from above
    assert published.finished() and published.files_dir == copy and published.finished_summary() == good
