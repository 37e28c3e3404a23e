"""A recorded run read back as transitions (s, action, outcome, s'): grasp_cell run --record
with the scripted floor policy, then grasp_cell dataset on its bag."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from grasp_cell.bags.dataset import load_bag, save_npz
from grasp_cell.cell.run import RunSpec, run_cell
from grasp_cell.cell.run_directory import RunDirectory, executed_grasps

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    # 8 attempts: the last outcome or s' may race the stop, and the tests below need >= 5
    # complete transitions whatever the scenes turn out to be
    spec = RunSpec(name="bagged", attempts=8, out=out, record=True, node_params={
        "grasp_sim_node": {"seed": 4, "camera_rate": 0.5}, "heightmap_node": {},
        "scripted_policy": {"mode": "heuristic"}})
    summary = run_cell(spec, show_progress=False)
    assert summary["error"] is None, summary["error"]
    return spec.run_dir, summary


def test_bag_becomes_transitions_matching_the_outcomes(recorded_run, tmp_path):
    run_dir, summary = recorded_run
    assert (run_dir / "bag" / "metadata.yaml").is_file()
    dataset = load_bag([run_dir / "bag"])
    rows = executed_grasps(RunDirectory(run_dir).read_outcomes())
    success_by_attempt = {int(r["attempt"]): r["success"] == "true" for r in rows}
    grasps = [t for t in dataset.transitions if t.primitive == "grasp"]
    # The run starts the policy once the recorder hears the sim, and the policy sends only
    # when the recorder listens too: every attempt is in the bag from #1 on (the last one's
    # outcome may race the stop).
    assert sorted(t.outcome.attempt for t in grasps)[:7] == list(range(1, 8)), [t.outcome.attempt for t in grasps]
    for t in grasps:
        assert t.outcome.success == success_by_attempt[t.outcome.attempt], t.outcome
    for t in grasps:
        assert t.color.shape == (224, 224, 3) and t.depth.shape == (224, 224)
        assert np.nanmax(t.depth) > 0.01  # objects stand on the table in s
    complete = [t for t in grasps if t.next_depth is not None]
    assert len(complete) >= 5
    lifted = [t for t in complete if t.outcome.success and not t.outcome.scene_reset]
    for t in lifted:  # a lifted object leaves s': fewer raised cells there than in s
        assert (np.nan_to_num(t.next_depth) > 0.01).sum() < (np.nan_to_num(t.depth) > 0.01).sum()
    summary_printout = dataset.summary()
    assert summary_printout["grasp_attempts"] == len(grasps)
    npz = save_npz(dataset, tmp_path / "transitions.npz")
    with np.load(npz, allow_pickle=False) as arrays:
        assert arrays["depth"].shape == (len(complete), 224, 224)
        assert arrays["success"].dtype == bool
        names = list(arrays["primitives"])
        stored = [t.primitive for t in dataset.transitions if t.next_depth is not None]
        assert [names[i] for i in arrays["primitive"]] == stored


def test_dataset_cli_prints_a_summary(recorded_run, tmp_path):
    run_dir, _ = recorded_run
    result = subprocess.run([sys.executable, "-m", "grasp_cell.cli", "dataset", str(run_dir / "bag"),
                             "--npz", str(tmp_path / "d.npz")], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    printed = json.loads(result.stdout[: result.stdout.rindex("}") + 1])
    assert printed["grasp_attempts"] >= 5 and "grasp_success_rate" in printed
    assert (tmp_path / "d.npz").is_file()


def test_bag_prefills_the_policy_replay_memory(recorded_run, tmp_path):
    from grasp_cell.bags.dataset import prefill_checkpoint
    from node_process import node_process
    from policy_node.agent import DQNAgent

    run_dir, _ = recorded_run
    dataset = load_bag([run_dir / "bag"])
    assert dataset.grid is not None and dataset.grid.shape == (224, 224)
    path, added = prefill_checkpoint(dataset, tmp_path / "prefill")
    complete = [t for t in dataset.transitions if t.next_depth is not None]
    assert added == len(complete) >= 5
    agent = DQNAgent.load(tmp_path / "prefill")[0]
    assert len(agent.memory) == added
    rewards = sorted(s.reward for s in agent.memory.get(list(range(added))))
    assert rewards.count(1.0) == sum(t.outcome.success for t in complete if t.primitive == "grasp")

    log = tmp_path / "policy.log"
    params = {"run_dir": str(tmp_path / "policy_run"), "init_checkpoint": str(tmp_path / "prefill")}
    with node_process("policy_node.node", params=params, log_path=log):
        import time

        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and "loaded checkpoint" not in log.read_text():
            time.sleep(0.2)
    assert f"{added} experiences" in log.read_text(), log.read_text()[-1500:]


def without_topic(bag: Path, topic: str, out: Path) -> Path:
    """A copy of `bag` less `topic`, message for message (a bag as recorded before that topic existed)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as reader, Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        kept = [c for c in reader.connections if c.topic != topic]
        copies = {c.id: writer.add_connection(c.topic, c.msgtype, typestore=reader.typestore) for c in kept}
        for connection, log_time, raw in reader.messages(connections=kept):
            writer.write(copies[connection.id], log_time, raw)
    return out


def test_outcomes_come_from_the_typed_topic_and_agree_with_the_diagnostic_one(recorded_run, tmp_path):
    from cell_contract import names as contract

    run_dir, _ = recorded_run
    typed = load_bag([run_dir / "bag"])
    assert typed.summary()["outcomes_from"] == contract.ACTION_OUTCOME
    older = load_bag([without_topic(run_dir / "bag", contract.absolute(contract.ACTION_OUTCOME), tmp_path / "older")])
    assert older.summary()["outcomes_from"] == contract.OUTCOME

    def key(t):
        o = t.outcome
        return (t.primitive, t.x, t.y, o.attempt, o.success, o.object_shape, o.scene_reset, o.stamp_ns,
                t.next_depth is not None)
    assert [key(t) for t in typed.transitions] == [key(t) for t in older.transitions]
    assert len(typed.transitions) >= 5 and typed.rejected == older.rejected
