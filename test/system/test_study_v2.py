"""grasp_cell study (protocol schema 2) on a tiny protocol: real cells over DDS, a run killed mid-segment and
resumed, the conflict shift switching the target, the probes, every output file and the schema-2 summary."""

import csv
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from grasp_cell.study.protocol import ProtocolError, load_protocol, parse_protocol, subset

REPO = Path(__file__).resolve().parents[2]
BLOCKS, NOVEL = "blocks", "irregular"  # the object sets before and after the shift, as in the study

TINY = {
    "schema": 2, "name": "tiny", "attempts": 4, "shift_after": 2, "seeds": [0],
    "strategies": ["tail"], "floors": ["random"], "oracle": False,
    # one grasp per probe (each probe is a cell of its own): the checks below need no more
    "probe_points": [0, 2, 4], "probe_attempts": 1, "recovery_final_points": [4],
    "learner": {"batch_size": 2}, "sim": {"num_objects": 3, "camera_rate": 0.5}, "probe_sim": {}, "probe_policy": {"grasp_only": True},
    "probe_seeds": {"pre": 990001, "post": 990002},
    "protocols": {
        "novelty": {"metric": "success", "pre": {"object_set": BLOCKS}, "post": {"object_set": NOVEL}},
        "conflict": {"metric": "target_hit", "pre": {"object_set": BLOCKS, "target_shape": "cube"},
                     "post": {"object_set": BLOCKS, "target_shape": "cylinder"}, "policy": {"grasp_only": True}},
    },
}


def study(out: Path, protocol: Path, *flags: str, **kwargs) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "grasp_cell.cli", "study", "--protocol", str(protocol),
                             "--out", str(out / "runs"), "--results", str(out / "results"), *flags],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **kwargs)


def finish(process: subprocess.Popen, timeout: float = 600) -> tuple[int, str]:
    try:
        output, _ = process.communicate(timeout=timeout)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
    return process.returncode, output


def grasps(path: Path, column: str = "success") -> list[dict]:
    with open(path) as handle:
        return [r for r in csv.DictReader(handle) if r["primitive"] == "grasp" and r["executed"] == "1"]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("study_v2")
    protocol = out / "protocol.yaml"
    protocol.write_text(yaml.safe_dump(TINY))
    return out, protocol


def test_protocol_validation():
    parse_protocol(TINY)
    for change, message in [({"schema": 1}, "schema: 2"), ({"shift_after": 4}, "shift_after"),
                            ({"probe_points": [0, 4]}, "include shift_after"),
                            ({"probe_seeds": {"pre": 3, "post": 990002}}, "never trained on"),
                            ({"strategies": ["tail", "none"]}, "strategies from"),
                            ({"sim": {"seed": 1}}, "seeds come from"), ({"colour": 1}, "unknown")]:
        with pytest.raises(ProtocolError, match=message):
            parse_protocol({**TINY, **change})
    with pytest.raises(ProtocolError, match="not in the protocol"):
        subset(parse_protocol(TINY), seeds=[7])


def test_the_schedule_pairs_seeds_and_never_trains_on_probe_scenes(tiny):
    from grasp_cell.study.driver import study_runs

    _, path = tiny
    protocol = load_protocol(path)
    runs = {(r.shift.name, r.agent): r for r in study_runs(protocol, Path("/nowhere"))}
    learner, floor = runs[("conflict", "tail")], runs[("conflict", "random")]
    learner_segments = {s.name: learner.spec(s) for s in learner.steps() if s.kind == "train"}
    floor_segments = {s.name: floor.spec(s) for s in floor.steps() if s.kind == "train"}
    assert list(learner_segments) == ["seg-01-0000-0002", "seg-02-0002-0004"]
    assert list(floor_segments) == ["seg-02-0002-0004"]  # a fixed rule runs the post-shift scenes only
    # the same segment: the same sim seed and task for every agent
    assert floor_segments["seg-02-0002-0004"].node_params["grasp_sim_node"] == \
        learner_segments["seg-02-0002-0004"].node_params["grasp_sim_node"]
    pre, post = (learner_segments[n].node_params for n in learner_segments)
    assert pre["grasp_sim_node"]["target_shape"] == "cube" and post["grasp_sim_node"]["target_shape"] == "cylinder"
    assert post["policy_node"]["target_shape"] == "cylinder" and post["policy_node"]["grasp_only"] is True
    assert post["policy_node"]["init_checkpoint"].endswith("seg-01-0000-0002/checkpoints")
    assert "init_checkpoint" not in pre["policy_node"]
    probes = [learner.spec(s) for s in learner.steps() if s.kind == "probe"]
    assert all(p.node_params["policy_node"]["eval"] is True for p in probes)
    assert all(p.node_params["policy_node"]["grasp_only"] is True for p in probes)
    training_seeds = {s.node_params["grasp_sim_node"]["seed"] for s in learner_segments.values()}
    assert not training_seeds & set(protocol.probe_seeds.values())


def test_a_conflict_run_killed_mid_segment_resumes_cleanly_and_switches_the_target(tiny):
    out, protocol = tiny
    process = study(out, protocol, "--protocols", "conflict", "--agents", "tail")
    segment = out / "runs" / "conflict" / "tail-seed0" / "seg-01-0000-0002"
    deadline = time.monotonic() + 300
    while not (segment / "logs" / "policy_node.log").exists() and time.monotonic() < deadline:
        time.sleep(0.2)
        assert process.poll() is None, process.communicate()[0][-3000:]
    time.sleep(3.0)  # mid-segment: the cell is up and working
    process.send_signal(signal.SIGTERM)
    code, output = finish(process)
    assert code == 1 and "interrupted" in output, output[-3000:]
    run = out / "runs" / "conflict" / "tail-seed0"
    assert not (run / "summary.json").exists()
    probe_stamp = (run / "probe-0000-pre" / "summary.json").stat().st_mtime_ns

    # resumed, with the floor beside it: only the learner's unfinished steps run again
    code, output = finish(study(out, protocol, "--protocols", "conflict"))
    assert code == 0, output[-4000:]
    assert (run / "probe-0000-pre" / "summary.json").stat().st_mtime_ns == probe_stamp  # done steps are kept
    assert "tail-seed0: probe-0000-pre (" not in output and "tail-seed0: seg-01-0000-0002 (" in output
    rows = grasps(run / "outcomes.csv")
    assert len(rows) == 4 and [r["segment"] for r in rows] == ["1", "1", "2", "2"]
    with open(run / "probes.csv") as handle:
        probes = list(csv.DictReader(handle))
    assert [(p["attempt"], p["task"]) for p in probes] == [(str(a), t) for a in (0, 2, 4) for t in ("pre", "post")]
    assert all(int(p["grasps"]) == TINY["probe_attempts"] for p in probes)
    # a probe is frozen: the policy did not learn (no update times) and kept no checkpoint
    with open(run / "probe-0002-post" / "attempts.csv") as handle:
        assert all(r["update_ms"] == "" for r in csv.DictReader(handle))
    assert not (run / "seg-01-0000-0002" / "checkpoints").exists()  # superseded
    assert (run / "seg-02-0002-0004" / "checkpoints" / "agent.pt").is_file()  # the trained policy stays
    assert (out / "results" / "runs" / "conflict" / "tail-seed0" / "outcomes.csv").is_file()

    # the conflict shift: the target switches, and the metric is the target hit
    assert [r["target_shape"] for r in rows] == ["cube", "cube", "cylinder", "cylinder"]
    summary = json.loads((run / "summary.json").read_text())
    hits = [1.0 if r["target_hit"] == "true" else 0.0 for r in rows]
    assert summary["metric"] == "target_hit" and summary["statistics"]["overall"] == pytest.approx(sum(hits) / 4)
    assert summary["statistics"]["attempts"] == 4 and summary["statistics"]["forgetting"] is not None
    for task, target in (("pre", "cube"), ("post", "cylinder")):
        assert {r["target_shape"] for r in grasps(run / f"probe-0004-{task}" / "outcomes.csv")} == {target}
    floor = out / "runs" / "conflict" / "random-seed0"
    assert len(grasps(floor / "outcomes.csv")) == 2  # the post-shift segment only
    assert [r["target_shape"] for r in grasps(floor / "outcomes.csv")] == ["cylinder", "cylinder"]

    code, output = finish(study(out, protocol, "--protocols", "conflict"))
    assert code == 0 and "2 finished; 0 to go" in output, output[-2000:]


def test_the_novelty_shift_gives_the_post_shift_scenes_the_novel_set(tiny):
    out, protocol = tiny
    code, output = finish(study(out, protocol, "--protocols", "novelty", "--agents", "random"))
    assert code == 0, output[-4000:]
    floor = out / "runs" / "novelty" / "random-seed0"
    training, probe = grasps(floor / "outcomes.csv"), grasps(floor / "probe-fixed-post" / "outcomes.csv")
    # the run's table holds its attempts exactly; a probe's cell may make a grasp more before it is stopped
    assert len(training) == 2 and len(probe) >= TINY["probe_attempts"]
    rows = training + probe
    assert {r["object_shape"] for r in rows if r["success"] == "true"} <= {"novel", ""}  # the irregular set's label
    assert json.loads((floor / "summary.json").read_text())["statistics"]["attempts"] == 2


def test_the_summary_has_schema_2(tiny):
    out, protocol = tiny
    code, output = finish(study(out, protocol, "--summary-only"))
    assert code == 0, output[-3000:]
    summary = json.loads((out / "results" / "summary.json").read_text())
    assert summary["schema"] == 2 and set(summary["protocols"]) == {"novelty", "conflict"}
    p = summary["protocols"]["conflict"]
    assert p["shift_after"] == 2 and p["attempts"] == 4 and p["seeds"] == [0]
    tail = p["strategies"]["tail"]
    assert tail["per_seed"][0]["seed"] == 0
    for key in ("overall", "after_shift", "first200_after_shift", "forgetting", "recovery_attempts"):
        assert key in tail["per_seed"][0] and set(tail[key]) >= {"mean", "ci95"}
    assert tail["after_shift"]["ci95"] is None  # one seed: no interval
    assert set(p["floors"]) == {"random", "heuristic"} and p["floors"]["random"]["after_shift"]["n"] == 1
    assert p["floors"]["heuristic"]["after_shift"]["n"] == 0 and p["oracle"]["after_shift"]["mean"] is None
    for name in ("success_vs_attempts_novelty.png", "probes_novelty.png", "success_vs_attempts_conflict.png",
                 "probes_conflict.png", "summary.md"):
        assert (out / "results" / name).stat().st_size > 0
    assert "| tail | 1 |" in (out / "results" / "summary.md").read_text()


def test_help_and_plan_print_without_running(tiny):
    out, protocol = tiny
    for args in (["--help"], ["study", "--help"]):
        result = subprocess.run([sys.executable, "-m", "grasp_cell.cli", *args], cwd=REPO, capture_output=True, text=True)
        assert result.returncode == 0 and "study" in result.stdout, result.stderr[-2000:]
    result = subprocess.run([sys.executable, "-m", "grasp_cell.cli", "study", "--protocol", str(protocol), "--out",
                             str(out / "planned"), "--plan"], cwd=REPO, capture_output=True, text=True)
    assert result.returncode == 0 and "novelty/tail-seed0: 0/8 steps" in result.stdout, result.stderr[-2000:]
    assert not (out / "planned").exists()


def test_runs_committed_under_results_count_as_finished_on_a_fresh_clone(tmp_path):
    """A fresh clone holds the finished runs under results/ and no run directories: they are not run again,
    and the summary still counts them."""
    committed = REPO / "results" / "study-v2"
    finished = sorted(p.parent.relative_to(committed / "runs").as_posix()
                      for p in (committed / "runs").glob("*/*/summary.json"))
    assert finished, "results/study-v2 holds no finished run"
    protocol = committed / "protocol.yaml"
    plan = subprocess.run([sys.executable, "-m", "grasp_cell.cli", "study", "--protocol", str(protocol),
                           "--out", str(tmp_path / "runs"), "--results", str(committed), "--plan"],
                          cwd=REPO, capture_output=True, text=True)
    assert plan.returncode == 0, plan.stderr[-2000:]
    states = dict(line.split(": ", 1) for line in plan.stdout.splitlines() if ": " in line)
    assert {run: states[run] for run in finished} == dict.fromkeys(finished, "finished")
    runs = {run: state for run, state in states.items() if "/" in run}
    assert len(runs) == 65 and set(finished) <= set(runs)
    # the runs not committed (none, once the study is finished) are still to run
    assert all(state.endswith("steps") for run, state in runs.items() if run not in finished)
    # without the results tree the same runs are not finished: the state comes from there
    bare = subprocess.run([sys.executable, "-m", "grasp_cell.cli", "study", "--protocol", str(protocol),
                           "--out", str(tmp_path / "runs"), "--plan"], cwd=REPO, capture_output=True, text=True)
    assert f"{finished[0]}: finished" not in bare.stdout
    assert not (tmp_path / "runs").exists()
