"""`grasp_cell screen`: offline scoring of learner settings on a recorded run's experiences."""

import json
import math

import numpy as np
import pytest

from grasp_cell.study import screen as learner_screen
from grasp_cell.cli import main as cli_main
from policy_node.agent import AgentConfig, DQNAgent
from policy_node.actions import GRASP, PUSH
from policy_node.replay import ReplayMemory
from policy_node.state import Observation

SIZE = 48


def scene(rng) -> tuple[Observation, tuple[int, int]]:
    """A bare table with one 6-cell-wide box; returns the state and the box's centre cell."""
    color = np.full((SIZE, SIZE, 3), 140, np.uint8)
    depth = np.zeros((SIZE, SIZE), np.float32)
    r, c = (int(v) for v in rng.integers(8, SIZE - 8, 2))
    color[r - 3:r + 3, c - 3:c + 3] = (200, 40, 40)
    depth[r - 3:r + 3, c - 3:c + 3] = 0.04
    return Observation(color, depth), (r, c)


def recorded_run(tmp_path, experiences: int = 40):
    """A replay file like a finished run's: grasps on the box succeed, grasps on the table fail."""
    rng = np.random.default_rng(0)
    memory = ReplayMemory(1000)
    grasps = []
    for k in range(experiences):
        state, (r, c) = scene(rng)
        if k % 5 == 4:
            memory.add(state, PUSH, 3, r, c, reward=0.0, label=0.0)
            continue
        on_box = k % 2 == 0
        row, col = (r, c) if on_box else ((r + 15) % SIZE, (c + 15) % SIZE)
        memory.add(state, GRASP, int(rng.integers(16)), row, col, reward=float(on_box), label=float(on_box))
        grasps.append(on_box)
    checkpoints = tmp_path / "run" / "checkpoints"
    checkpoints.mkdir(parents=True)
    memory.save(checkpoints / "replay-00000040-00000040.npz")
    return tmp_path / "run", grasps


def test_auc_and_brier_on_known_values():
    assert learner_screen.auc([0.9, 0.8, 0.1, 0.2], [1, 1, 0, 0]) == 1.0
    assert learner_screen.auc([0.1, 0.2, 0.9, 0.8], [1, 1, 0, 0]) == 0.0
    assert learner_screen.auc([0.5, 0.5], [1, 0]) == 0.5  # a tie counts half
    assert math.isnan(learner_screen.auc([0.3, 0.4], [1, 1]))  # no failure to rank against
    assert learner_screen.brier([2.0, -1.0], [1, 0]) == 0.0  # Q is clipped to [0, 1]
    assert learner_screen.brier([0.5], [1]) == pytest.approx(0.25)


def test_parse_setting_types_values_by_agent_field():
    assert learner_screen.parse_setting("lr=3e-4, batch_size=8,replay=tail,replay_relabel=true") == {
        "lr": 3e-4, "batch_size": 8, "replay": "tail", "replay_relabel": True}
    assert learner_screen.parse_setting("") == {}
    with pytest.raises(ValueError, match="agent parameter"):
        learner_screen.parse_setting("learning_rate=1e-3")
    with pytest.raises(ValueError, match="true or false"):
        learner_screen.parse_setting("replay_relabel=maybe")


def test_find_replay_accepts_run_checkpoint_or_file(tmp_path):
    run, _ = recorded_run(tmp_path, experiences=5)
    replay = run / "checkpoints" / "replay-00000040-00000040.npz"
    for path in (run, run / "checkpoints", replay):
        assert learner_screen.find_replay(path) == (replay, None)
    with pytest.raises(FileNotFoundError, match="no replay"):
        learner_screen.find_replay(tmp_path / "nothing")


@pytest.mark.slow  # trains
def test_screen_scores_every_grasp_before_training_on_it(tmp_path, capsys):
    run, grasps = recorded_run(tmp_path)
    out = tmp_path / "screen.json"
    assert cli_main(["screen", str(run), "--setting", "", "--setting", "lr=1e-2,batch_size=4",
                     "--window", "20", "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["base_config"] == AgentConfig().to_dict()  # no agent.pt beside the replay file
    assert [r["setting"] for r in report["results"]] == [{}, {"lr": 0.01, "batch_size": 4}]
    for result in report["results"]:
        assert result["grasps"] == len(grasps)
        assert [w["experiences"] for w in result["windows"]] == [[0, 20], [20, 40]]
        assert sum(w["grasps"] for w in result["windows"]) == len(grasps)
        assert result["windows"][1]["success"] == pytest.approx(np.mean(grasps[len(grasps) // 2:]), abs=0.1)
        assert 0.0 <= result["auc_after_first_window"] <= 1.0
    # the same setting on the same experiences gives the same scores (seeded agent, one thread)
    again = learner_screen.screen(run, [{}], window=20)
    assert again["results"][0]["windows"] == report["results"][0]["windows"]
    # a fast learner separates box grasps from table grasps on the second half
    assert report["results"][1]["windows"][1]["auc"] > 0.7
    assert "| lr=0.01, batch_size=4 | 32 |" in capsys.readouterr().out


@pytest.mark.slow  # trains
def test_the_recorded_runs_config_is_the_baseline(tmp_path):
    run, _ = recorded_run(tmp_path, experiences=10)
    recorded = run / "checkpoints" / "replay-00000040-00000040.npz"
    kept = recorded.read_bytes()
    DQNAgent(AgentConfig(lr=2e-3, batch_size=2, seed=5)).save(run / "checkpoints")  # removes other replay files
    recorded.write_bytes(kept)
    report = learner_screen.screen(run, [{}, {"batch_size": 3}], window=5, parallel=2)
    assert report["replay"] == str(recorded)
    assert (report["base_config"]["lr"], report["base_config"]["seed"]) == (2e-3, 5)
    assert [r["config"] for r in report["results"]] == [{}, {"batch_size": 3}]
    assert all(r["grasps"] == 8 for r in report["results"])
