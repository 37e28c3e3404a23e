"""grasp_cell.baselines.train: SB3 DQN and the cell's pixel DQN end to end on real physics, tiny budgets."""

import csv
import json
import tempfile

import pytest

from grasp_cell import cli
from grasp_cell.baselines.train import (EVAL_SEED_BASE, PLOT_NAME, SUCCESS_HEADER, TIME_HEADER, BaselineConfig,
                                        CellDQNHyperparameters, EpisodeResult, SB3DQNHyperparameters, plot_success_ratio,
                                        read_success_csvs, run_baseline)
from grasp_cell.targeted.scoring import SeedOverlap, fresh_scene_chance

IDENTIFIER_MASK = "identifier:models/targeted/identifier.pt"

TINY_SCENE = {"object_set": "mixed", "num_objects": 3, "max_actions": 2, "target_shape": "cube"}


def read_rows(path):
    with open(path, newline="") as handle:
        return list(csv.reader(handle))


def test_checkpoints_cover_the_budget_and_end_on_it():
    assert BaselineConfig(timesteps=1000, eval_every=250).checkpoints() == [250, 500, 750, 1000]
    assert BaselineConfig(timesteps=10, eval_every=4).checkpoints() == [4, 8, 10]
    assert BaselineConfig(timesteps=8).checkpoints() == [2, 4, 6, 8]  # default: quarters
    with pytest.raises(ValueError):
        BaselineConfig(algo="ppo")


@pytest.mark.slow  # trains
def test_sb3_dqn_trains_and_writes_the_success_csv(tmp_path, monkeypatch):
    scratch = tmp_path / "tempdir"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))  # where SB3's default logger would make its folder
    config = BaselineConfig(algo="dqn", timesteps=8, eval_every=4, eval_episodes=1, eval_runs=2, seed=3,
                            out=str(tmp_path / "out"), model_dir=str(tmp_path / "models"), progress=False, **TINY_SCENE)
    hyperparameters = SB3DQNHyperparameters(learning_starts=2, batch_size=2, buffer_size=64, target_update_interval=4)
    summary = run_baseline(config, hyperparameters)

    rows = read_rows(tmp_path / "out" / "success_dqn.csv")
    assert tuple(rows[0]) == SUCCESS_HEADER == ("algo", "ts", "#episodes", "success")
    assert [(r[0], int(r[1]), int(r[2])) for r in rows[1:]] == [("DQN", 4, 1)] * 2 + [("DQN", 8, 1)] * 2
    assert all(0.0 <= float(r[3]) <= 1.0 for r in rows[1:])
    assert tuple(read_rows(tmp_path / "out" / "time_to_grasp_dqn.csv")[0]) == TIME_HEADER
    assert len(read_rows(tmp_path / "out" / "train_dqn.csv")) == 1 + 8  # every training attempt
    assert summary["attempts"] == 8 and summary["gradient_updates"] >= 8 - 2
    assert [c["ts"] for c in summary["checkpoints"]] == [4, 8]
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["dqn"]["hyperparameters"]["learning_starts"] == 2
    assert (tmp_path / "out" / PLOT_NAME).stat().st_size > 1000
    assert (tmp_path / "models" / "dqn-seed3" / "model.zip").is_file()
    assert not list(scratch.glob("SB3-*"))  # no empty log folder left behind


@pytest.mark.slow  # trains
def test_cell_dqn_drives_the_env_with_world_actions(tmp_path):
    args = cli.build_parser().parse_args([
        "baselines", "--algo", "cell_dqn", "--timesteps", "3", "--eval-every", "3", "--eval-episodes", "1",
        "--eval-runs", "1", "--num-objects", "3", "--max-actions", "2", "--out", str(tmp_path / "out"),
        "--model-dir", str(tmp_path / "models"), "--no-progress"])
    assert args.handler == "grasp_cell.baselines.train"
    module = __import__(args.handler, fromlist=["main"])
    module.main(args)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())["cell_dqn"]
    assert summary["attempts"] == 3 and summary["gradient_updates"] >= 3  # one online step per attempt
    assert summary["env"]["observation_size"] == 224
    rows = read_rows(tmp_path / "out" / "success_cell_dqn.csv")
    assert tuple(rows[0]) == SUCCESS_HEADER and rows[1][:3] == ["CellDQN", "3", "1"]
    assert (tmp_path / "models" / "cell_dqn-seed0" / "agent.pt").is_file()


def test_plot_puts_every_algorithm_of_the_directory_side_by_side(tmp_path):
    for algo, label, values in (("dqn", "DQN", (0.2, 0.4)), ("ddpg", "DDPG", (0.1, 0.1))):
        with open(tmp_path / f"success_{algo}.csv", "w") as handle:
            handle.write("algo,ts,#episodes,success\n")
            for ts, value in zip((500, 1000), values):
                handle.write(f"{label},{ts},20,{value}\n{label},{ts},20,{value + 0.1}\n")
    curves = read_success_csvs(tmp_path)
    assert curves["DQN"][1000] == [0.4, 0.5] and set(curves) == {"DQN", "DDPG"}
    assert plot_success_ratio(tmp_path).stat().st_size > 1000


def test_hyperparameters_must_match_the_algorithm(tmp_path):
    with pytest.raises(TypeError, match="SB3DQNHyperparameters"):
        run_baseline(BaselineConfig(algo="dqn", out=str(tmp_path)), CellDQNHyperparameters())


@pytest.mark.slow  # real physics and four updates, about 10 s
def test_cell_dqn_goes_through_the_nodes_loop_and_judges_rewards_as_the_env_does():
    from policy_node.agent import AgentConfig, DQNAgent
    from policy_node.loop import CellLoop

    from grasp_cell.baselines.train import cell_loop, cell_observation, env_options, execute_pending, make_env

    env = make_env(env_options(BaselineConfig(algo="cell_dqn", **TINY_SCENE)))
    try:
        agent = DQNAgent(AgentConfig(network="small", num_rotations=4, batch_size=0, grasp_only=True, seed=2))
        loop, cell = cell_loop(agent, env), CellLoop(env.unwrapped.grid)
        _, info = env.reset(seed=4)
        loop.act(cell, cell_observation(info))
        for _ in range(4):
            decided = agent.steps
            (_, reward, terminated, truncated, info), step = execute_pending(env, loop, cell)
            assert step.result.reward == reward and step.result.future == info["future"]
            assert step.outcome is env.unwrapped.last_outcome and not step.learnt
            over = terminated or truncated
            assert (step.next_pending is None) == over and agent.steps == decided + (not over)
            loop.learn(step)
            if over:
                _, info = env.reset()
                loop.restart(cell, cell_observation(info))
        assert agent.updates == 4
    finally:
        env.close()


def test_test_seeds_must_differ_from_the_training_and_checkpoint_seeds():
    with pytest.raises(SeedOverlap, match=r"\[5101\] are training"):
        BaselineConfig(seed=5101, test_seeds=(5101, 5102))
    with pytest.raises(SeedOverlap, match="selection"):
        BaselineConfig(eval_runs=2, test_seeds=(5101, EVAL_SEED_BASE + 1))
    with pytest.raises(SeedOverlap, match="repeated"):
        BaselineConfig(test_seeds=(5101, 5101))
    with pytest.raises(ValueError, match="cell_dqn"):
        BaselineConfig(algo="dqn", test_model="targeted", test_seeds=(5101,))
    args = cli.build_parser().parse_args(["baselines", "--algo", "dqn", "--seed", "5103", "--test-seeds", "5103"])
    with pytest.raises(SystemExit, match="training"):
        __import__(args.handler, fromlist=["main"]).main(args)
    assert BaselineConfig(seed=0, test_seeds=(5101,)).recorded_seeds == {"training": [0], "selection": [EVAL_SEED_BASE,
                                                                           EVAL_SEED_BASE + 1, EVAL_SEED_BASE + 2]}


def test_an_env_episode_is_scored_as_the_cells_are():
    hit = EpisodeResult(True, False, 1.5, 2, "cube", "cube").scored(index=3, attempts_before=7)
    assert (hit.end, hit.target_shape, hit.lifted_shape, hit.grasps, hit.actions, hit.end_attempt, hit.sim_s) == \
        ("target", "cube", "cube", 2, 2, 9, 1.5) and hit.hit
    assert EpisodeResult(False, True, 1.0, 1, "cube", "bar").scored(0, 0).end == "other"
    assert EpisodeResult(False, False, 9.0, 10, "cube").scored(0, 0).end == "reset"
    assert fresh_scene_chance(8, 8) == round((1 + 7 / 8) / 8, 4)  # the first object is the target, 1/8 of the others


@pytest.mark.slow  # real physics: two tiny trainings' worth of episodes and the shipped network's
def test_the_targeted_test_scores_a_trained_and_a_shipped_network_per_test_seed(tmp_path):
    common = ["--object-set", "blocks", "--num-objects", "3", "--retarget", "--random-colours", "--target-mask",
              IDENTIFIER_MASK, "--test-seeds", "5101", "5102", "--test-episodes", "2", "--no-progress"]
    for name, extra in (("trained", ["--timesteps", "2", "--eval-runs", "1", "--eval-episodes", "1", "--max-actions", "2",
                                     "--model-dir", str(tmp_path / "models")]),
                        ("shipped", ["--test-model", "targeted", "--model-dir", ""])):
        args = cli.build_parser().parse_args(["baselines", "--algo", "cell_dqn", "--out", str(tmp_path / name),
                                              *common, *extra])
        assert __import__(args.handler, fromlist=["main"]).main(args) == 0
    for name, attempts in (("trained", 2), ("shipped", 0)):
        summary = json.loads((tmp_path / name / "summary.json").read_text())["cell_dqn"]
        assert summary["attempts"] == attempts
        test = summary["test"]
        assert test["seeds"]["test"] == [5101, 5102] and test["max_actions"] == 10  # the sim's max_failures
        assert set(test["per_seed"]) == {"5101", "5102"}
        for score in test["per_seed"].values():
            assert score["episodes"] == 2 and score["target_lifts"] + score["wrong_lifts"] + score["resets_without_lift"] == 2
            assert score["grasps"] >= 2 and sum(n for _, n in score["by_target"].values()) == 2
        assert test["summary"]["success_ratio"]["n"] == 2 and test["chance_random_object"] == fresh_scene_chance(3, 8)
        assert summary["env"]["random_colours"] and summary["env"]["retarget_each_scene"]
    trained = json.loads((tmp_path / "trained" / "summary.json").read_text())["cell_dqn"]
    # the identifier's seeds count too: it trained on one and was chosen on another
    assert trained["hyperparameters"]["hindsight"] and trained["test"]["seeds"] == {
        "test": [5101, 5102], "training": [0, 1001], "selection": [2002, EVAL_SEED_BASE]}
    shipped = json.loads((tmp_path / "shipped" / "summary.json").read_text())["cell_dqn"]
    assert shipped["test"]["model"] == "targeted" and shipped["test"]["seeds"]["training"] == [0, 1001]
