"""The targeted-shape paper's metrics (targeted_metrics) on synthetic outcomes.csv files written the way
`grasp_cell run` writes them, and the run flags that start a targeted cell."""

import csv
import json

import pytest

from cell_contract.outcome import Outcome
from grasp_cell.cli import build_parser
from grasp_cell.cell.run import spec_from_args
from grasp_cell.cell.run_directory import OUTCOME_COLUMNS, RunDirectory, outcome_rows
from grasp_cell.targeted.targeted_metrics import episodes_from_outcomes, evaluate_run, success_rows, time_to_grasp

S = 1_000_000_000  # ns per second


class Stream:
    """Outcomes as the sim publishes them: attempt counter, sim clock, target cube."""

    def __init__(self, target="cube"):
        self.target, self.attempt, self.clock_ns, self.outcomes = target, 0, 10 * S, []

    def add(self, primitive="grasp", lifted="", reset=False, executed=True, seconds=2.0, along=()):
        self.clock_ns += int(seconds * S) if executed else 0
        self.attempt += primitive == "grasp" and executed
        self.outcomes.append(Outcome(primitive, executed, attempt=self.attempt, success=bool(lifted) if primitive == "grasp" else True,
                                     object_shape=lifted, target_shape=self.target, target_hit=lifted == self.target,
                                     scene_reset=reset, stamp_ns=self.clock_ns, x=0.5, y=0.0, z=0.02, yaw=0.0,
                                     lifted_shapes=",".join(([lifted] if lifted else []) + list(along))))
        return self

    def rows(self, tmp_path):
        RunDirectory(tmp_path).write_outcomes(outcome_rows(self.outcomes), OUTCOME_COLUMNS)
        return RunDirectory(tmp_path).read_outcomes()


def test_episodes_end_at_a_lift_or_a_reset(tmp_path):
    s = Stream()
    s.add().add("push").add(lifted="cube", reset=True)  # 1: miss, push, target lifted (last target: reset) -> hit
    s.add(lifted="cylinder")  # 2: another object lifted first -> failure
    s.add(executed=False).add(lifted="cube", seconds=3.0)  # 3: a rejection is no action; hit after 1 action, 3 s
    for _ in range(9):
        s.add()
    s.add(reset=True)  # 4: ten failed grasps, the sim gives up on the scene -> failure, nothing lifted
    s.add()  # open at the end of the run: no episode
    episodes = episodes_from_outcomes(s.rows(tmp_path), first_start_ns=9 * S)
    assert [e.end for e in episodes] == ["target", "other", "target", "reset"]
    assert [e.actions for e in episodes] == [3, 1, 1, 10]
    assert [e.grasps for e in episodes] == [2, 1, 1, 10]
    assert [e.rejected for e in episodes] == [0, 0, 1, 0]
    assert [e.lifted_shape for e in episodes] == ["cube", "cylinder", "cube", ""]
    assert [e.scene_reset for e in episodes] == [True, False, False, True]
    assert episodes[0].sim_s == pytest.approx(7.0)  # from the first state (9 s) to the lift (16 s)
    assert episodes[2].sim_s == pytest.approx(3.0)
    assert [e.end_attempt for e in episodes] == [2, 3, 4, 14]
    assert episodes_from_outcomes(s.rows(tmp_path))[0].sim_s is None, "without attempts.csv the first start is unknown"

    ttg = time_to_grasp(episodes)
    assert ttg["successful_episodes"] == 2 and ttg["actions"]["mean"] == 2.0 and ttg["sim_s"]["mean"] == pytest.approx(5.0)


def test_success_rows_are_blocks_of_n_episodes_in_the_papers_format(tmp_path):
    s = Stream()
    for lifted in ("cube", "cube", "cuboid", "cube", "cube", "cube", "novel"):
        s.add(lifted=lifted)
    episodes = episodes_from_outcomes(s.rows(tmp_path))
    rows = success_rows(episodes, 3, "DQN")
    assert rows == [{"algo": "DQN", "ts": 3, "#episodes": 3, "success": pytest.approx(2 / 3, abs=1e-4)},
                    {"algo": "DQN", "ts": 6, "#episodes": 3, "success": 1.0}]  # the 7th episode: incomplete block
    frozen = success_rows(episodes, 2, "DQN-eval", ts=2000, tests=2)
    assert [(r["ts"], r["success"]) for r in frozen] == [(2000, 1.0), (2000, 0.5)]
    with pytest.raises(ValueError):
        success_rows(episodes, 0, "DQN")


def test_evaluate_run_writes_the_csv_and_the_summary(tmp_path):
    s = Stream()
    for k in range(12):
        s.add()  # a failed grasp first: two actions per hit
        s.add(lifted="cube" if k % 4 else "triangular_prism")
    s.rows(tmp_path)
    with open(tmp_path / "attempts.csv", "w", newline="") as handle:
        csv.writer(handle).writerows([["action", "stamp_ns"], [1, 10 * S]])
    summary = evaluate_run(tmp_path, episodes_per_test=4, algo="DQN-tail-targeted")
    with open(tmp_path / "success.csv", newline="") as handle:
        lines = handle.read().splitlines()
    assert lines[0] == "algo,ts,#episodes,success"
    assert lines[1:] == [f"DQN-tail-targeted,{ts},4,0.75" for ts in (8, 16, 24)]  # two grasps per episode
    assert summary["success_ratio_mean"] == 0.75 and summary["test_runs"] == 3 and summary["episodes"] == 12
    assert summary["episodes_ended_by"] == {"target": 9, "other": 3, "reset": 0}
    assert summary["wrong_lifts_with_the_target_along"] == 0 and summary["success_ratio_counting_those"] == 0.75
    assert summary["time_to_grasp"]["actions"]["mean"] == 2.0 and summary["time_to_grasp"]["sim_s"]["mean"] == 4.0
    assert json.loads((tmp_path / "targeted.json").read_text())["success_ratio_mean"] == 0.75
    assert (tmp_path / "targeted_success.png").stat().st_size > 1000
    assert (tmp_path / "episodes.csv").is_file()


def test_run_flags_start_a_targeted_cell(tmp_path):
    identifier = tmp_path / "id.pt"
    args = build_parser().parse_args(["run", "--target-shape", "cube", "--identifier", str(identifier),
                                      "--out", str(tmp_path), "--name", "t"])
    spec = spec_from_args(args)
    assert spec.node_params["grasp_sim_node"]["target_shape"] == "cube"
    policy = spec.node_params["policy_node"]
    assert policy["target_shape"] == "cube" and policy["identifier"] == str(identifier.resolve())
    assert policy["grasp_only"] == "true", "a targeted run is grasp-only unless --pushes"
    assert "eval" not in policy
    pushes = spec_from_args(build_parser().parse_args(["run", "--target-shape", "novel", "--pushes",
                                                       "--eval-from", str(tmp_path / "ckpt")]))
    policy = pushes.node_params["policy_node"]
    assert "grasp_only" not in policy and policy["eval"] == "true" and policy["precision"] == "fp32"
    assert policy["init_checkpoint"] == str((tmp_path / "ckpt").resolve())
    plain = spec_from_args(build_parser().parse_args(["run"]))
    assert "target_shape" not in plain.node_params["grasp_sim_node"] and "identifier" not in plain.node_params["policy_node"]
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "--target-shape", "sphere"])


def test_wrong_lifts_that_brought_the_target_up_too_are_counted(tmp_path):
    s = Stream()
    s.add(lifted="novel", reset=True, along=["cube"])  # the last cube came up under the novel object
    s.add(lifted="cube", reset=True)
    s.add(lifted="cuboid", along=["cylinder"])  # two wrong objects: a double lift, no target along
    s.add(lifted="cuboid")
    s.rows(tmp_path)
    summary = evaluate_run(tmp_path, episodes_per_test=4)
    assert summary["episodes_ended_by"] == {"target": 1, "other": 3, "reset": 0}
    assert summary["double_lifts_counted_from"] == "lifted_shapes"
    assert summary["wrong_lifts_with_the_target_along"] == 1 and summary["multi_object_lifts"] == 2
    assert summary["success_ratio_counting_those"] == pytest.approx(2 / 4, abs=1e-4)

    # outcomes.csv from before lifted_shapes: a wrong lift followed by a reset for want of a target
    legacy = tmp_path / "legacy"
    legacy.mkdir()
    with open(tmp_path / "outcomes.csv") as handle:
        rows = list(csv.DictReader(handle))
    with open(legacy / "outcomes.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=[k for k in rows[0] if k != "lifted_shapes"], extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    summary = evaluate_run(legacy, episodes_per_test=4)
    assert summary["double_lifts_counted_from"] == "resets after a wrong lift"
    assert summary["wrong_lifts_with_the_target_along"] == 1 and summary["multi_object_lifts"] is None


def test_retargeting_runs_report_success_per_target(tmp_path):
    s = Stream("cube")
    s.add(lifted="cube", reset=True).add(lifted="cuboid")
    s.target = "cylinder"  # the next scene drew another target
    s.add().add(lifted="cylinder", reset=True)
    s.rows(tmp_path)
    summary = evaluate_run(tmp_path, episodes_per_test=3)
    assert summary["target_shapes"] == ["cube", "cylinder"]
    assert summary["success_by_target"] == {"cube": {"episodes": 2, "success_ratio": 0.5},
                                            "cylinder": {"episodes": 1, "success_ratio": 1.0}}
    args = build_parser().parse_args(["run", "--target-shape", "cube", "--retarget", "--out", str(tmp_path), "--name", "r"])
    spec = spec_from_args(args)
    assert spec.node_params["grasp_sim_node"]["retarget_each_scene"] == "true"
    assert "target_shape" not in spec.node_params["policy_node"], "the policy follows the sim's target topic"
    with pytest.raises(SystemExit):
        spec_from_args(build_parser().parse_args(["run", "--retarget"]))


def test_outcome_rows_are_what_outcomes_csv_reads_back(tmp_path):
    s = Stream().add(lifted="cube", along=["novel"]).add(executed=False).add("push")
    assert s.rows(tmp_path) == outcome_rows(s.outcomes)  # run_cell keeps them in memory, no round trip
