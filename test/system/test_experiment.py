"""grasp_cell experiment on a tiny protocol: real cells over DDS, every output file, resume."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
# Enough attempts for both halves of the novelty schedule; two runs (a learner and a floor) of a few attempts
# check every file, the summary and resume as well as longer or more runs would.
ATTEMPTS, NOVELTY_AFTER = 6, 3


def experiment(out: Path, *flags: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "grasp_cell.cli", "experiment", "--out", str(out), *flags],
                          cwd=REPO, capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    flags = ("--attempts", str(ATTEMPTS), "--seeds", "0", "--strategies", "tail", "--floors", "random",
             "--novelty-after", str(NOVELTY_AFTER))
    result = experiment(out, *flags)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return out, flags, result


def test_every_output_file_with_the_right_columns(study):
    out, _, _ = study
    for name in ("tail-seed0", "random-seed0"):
        run = out / name
        with open(run / "outcomes.csv") as handle:
            rows = list(csv.DictReader(handle))
        assert sum(1 for r in rows if r["primitive"] == "grasp" and r["executed"] == "1") >= ATTEMPTS
        assert (run / "learning_curve.png").stat().st_size > 0
        assert json.loads((run / "summary.json").read_text())["error"] is None
    for name in ("tail-seed0",):
        with open(out / name / "metrics.csv") as handle:
            assert handle.readline().strip() == "algo,ts,#episodes,success"
        assert (out / name / "attempts.csv").is_file()
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["strategies"]) == {"tail", "random"}
    for stats in summary["strategies"].values():
        for key in ("overall_mean", "overall_std", "after_novelty_mean", "after_novelty_std",
                    "first_200_after_novelty_mean", "last_500_mean", "attempts_to_80", "seeds"):
            assert key in stats
        assert 0.0 <= stats["overall_mean"] <= 1.0 and stats["seeds"] == [0]
    assert summary["protocol"]["attempts"] == ATTEMPTS and summary["protocol"]["novelty_after"] == NOVELTY_AFTER
    assert "| tail |" in (out / "summary.md").read_text()
    assert (out / "success_vs_attempts.png").stat().st_size > 0


def test_resuming_skips_finished_runs(study):
    out, flags, _ = study
    stamp = (out / "tail-seed0" / "summary.json").stat().st_mtime_ns
    result = experiment(out, *flags)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "2 already finished; 0 to go" in result.stdout
    assert (out / "tail-seed0" / "summary.json").stat().st_mtime_ns == stamp


def test_summary_only_tabulates_a_subset_without_running(study):
    out, flags, _ = study
    stamp = (out / "tail-seed0" / "summary.json").stat().st_mtime_ns
    # a run killed after 2 attempts: its outcomes are there, but it is no result
    partial = out / "uniform-seed0"
    partial.mkdir()
    (partial / "outcomes.csv").write_text((out / "tail-seed0" / "outcomes.csv").read_text())
    (partial / "summary.json").write_text(json.dumps({"error": "interrupted", "attempts": 2}))
    # one more seed and one more strategy than were run: nothing starts, the table has what finished
    result = experiment(out, "--attempts", str(ATTEMPTS), "--seeds", "0", "1", "--strategies", "tail", "uniform",
                        "tail_prioritized", "--floors", "random", "--novelty-after", str(NOVELTY_AFTER), "--summary-only")
    assert result.returncode == 0, result.stderr[-2000:]
    assert not (out / "tail-seed1").exists() and not (out / "tail_prioritized-seed0").exists()
    assert (out / "tail-seed0" / "summary.json").stat().st_mtime_ns == stamp
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["strategies"]) == {"tail", "random"}
    assert sorted(p.name for p in partial.iterdir()) == ["outcomes.csv", "summary.json"]  # left as it was
    assert summary["strategies"]["tail"]["per_seed"]["0"]["commit"]
    assert "| tail |" in result.stdout
