"""grasp_cell.baselines.train: SB3 DQN and the cell's pixel DQN end to end on real physics, tiny budgets."""

import csv
import json

import pytest

from grasp_cell import cli
from grasp_cell.baselines.train import (PLOT_NAME, SUCCESS_HEADER, TIME_HEADER, BaselineConfig, CellDQNHyperparameters,
                                  SB3DQNHyperparameters, plot_success_ratio, read_success_csvs, run_baseline)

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
def test_sb3_dqn_trains_and_writes_the_success_csv(tmp_path):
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
