"""`grasp_cell baselines`: SB3 DQN and DDPG (the two agents of the targeted-shape paper, Reinforcement
Learning for Targeted 3D Object Top-Down Grasping with Emphasis on Selective Shape Manipulation) and the
cell's own pixel-wise DQN, trained on `GraspCell-v0` at equal attempt budgets and scored in that paper's
protocol.

Budget: one attempt = one env step = one primitive; every algorithm gets `timesteps` training attempts.
Evaluation (the paper's "average success ratio"): at every `eval_every` training attempts and at the
end, the frozen policy (greedy / deterministic) plays `eval_runs` test runs of `eval_episodes` episodes
each on a separate eval env; a run's success ratio = episodes whose target was lifted / episodes. Test
run r always starts from `reset(seed=EVAL_SEED_BASE + r)`, so every checkpoint and every algorithm
meets the same first scenes. Evaluation attempts do not count against the training budget.

Outputs in `out`: `success_<algo>.csv`, `time_to_grasp_<algo>.csv`, `train_<algo>.csv`, `summary.json` and
`success_ratio.png`, each rewritten after every checkpoint (grasp_cell.baselines.result_files says what each holds).
Models go to `model_dir` (default runs/baselines, git-ignored), never to `out`.

The targeted test (`test_seeds`): after training, the frozen policy plays `test_episodes` episodes from
`reset(seed=s)` for each test seed s, scored as `grasp_cell targeted-benchmark` scores the nodes' test
(grasp_cell.targeted.scoring: per seed, then the mean over seeds with a Student-t interval). A test episode ends
as it does in the cell: a lift, or the sim's `max_failures` failed grasps in a row, after which the sim would
reset the scene. Unlike the cell, every episode starts on a fresh scene (the env's reset), so the chance rate
is that of a random object of a fresh scene. The test seeds must differ from the training seed and from the
checkpoint evaluation's seeds (refused otherwise). `test_model` (cell_dqn only) skips training and tests a
trained network, e.g. the shipped targeted one, the same way.

The parts, one job a file: `config` (settings, hyperparameters, the env they make), `actors` (the policies that
play a step), `evaluation` (episodes, checkpoint and test scores), `result_files` (CSV, JSON, the plot), `trainers`
(SB3 and the cell's DQN); this module runs them in order and is the command (`add_arguments`, `main`).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict
from pathlib import Path

import torch

from cell_contract.run_tables import SUMMARY_JSON, read_document
from cell_contract.shapes import OBJECT_SETS
from grasp_cell.targeted.scoring import DEFAULT_TEST_SEEDS

from .actors import cell_loop, cell_observation, execute_pending, frozen_actor, load_network
from .config import (EVAL_SEED_BASE, BaselineConfig, CellDQNHyperparameters, SB3DDPGHyperparameters, SB3DQNHyperparameters,
                     env_options, make_env, test_env_options)
from .evaluation import EpisodeResult, targeted_test, test_document
from .result_files import PLOT_NAME, SUCCESS_HEADER, TIME_HEADER, ResultWriter, plot_success_ratio, read_success_csvs
from .trainers import save_model, train_cell_dqn, train_sb3

# what other code imports from the command's module (tests among it); each name is defined in one of the parts
__all__ = [
    "EVAL_SEED_BASE", "PLOT_NAME", "SUCCESS_HEADER", "TIME_HEADER", "BaselineConfig", "CellDQNHyperparameters",
    "EpisodeResult", "SB3DDPGHyperparameters", "SB3DQNHyperparameters", "add_arguments", "cell_loop", "cell_observation",
    "env_options", "execute_pending", "main", "make_env", "plot_success_ratio", "read_success_csvs", "run_baseline",
]


def run_baseline(config: BaselineConfig, hyperparameters=None) -> dict:
    """Train one algorithm for config.timesteps attempts with checkpoint evaluations; returns its summary.

    `hyperparameters`: an SB3DQNHyperparameters / SB3DDPGHyperparameters / CellDQNHyperparameters matching
    config.algo (None = their defaults, grasp_cell.baselines.config)."""
    expected = {"dqn": SB3DQNHyperparameters, "ddpg": SB3DDPGHyperparameters, "cell_dqn": CellDQNHyperparameters}
    if hyperparameters is not None and not isinstance(hyperparameters, expected[config.algo]):
        raise TypeError(f"{config.algo} takes {expected[config.algo].__name__}, got {type(hyperparameters).__name__}")
    torch.set_num_threads(config.threads)
    options = env_options(config)
    writer = ResultWriter(config, {}, options)
    if config.test_model:
        model = load_network(config.test_model, config.threads)
        writer.hyperparameters = {"test_model": config.test_model, "config": asdict(model.config)}
    else:
        train_env, eval_env = make_env(options), make_env(options)
        try:
            trainer = train_cell_dqn if config.algo == "cell_dqn" else train_sb3
            model = trainer(config, writer, train_env, eval_env, hyperparameters)
            writer.flush()
            save_model(config, model)
        finally:
            train_env.close()
            eval_env.close()
    if config.test_seeds:
        test_env = make_env(test_env_options(config))
        start = time.perf_counter()
        try:
            per_seed = targeted_test(test_env, frozen_actor(config, model), config.test_seeds, config.test_episodes,
                                     config.progress)
        finally:
            test_env.close()
        writer.test = test_document(config, per_seed, time.perf_counter() - start)
        writer.flush()
    return read_document(Path(config.out) / SUMMARY_JSON)[config.algo]



def add_arguments(parser) -> None:
    parser.add_argument("--algo", required=True, choices=("dqn", "ddpg", "cell_dqn"),
                           help="dqn: SB3 DQN (discrete, CnnPolicy); ddpg: SB3 DDPG (continuous, CnnPolicy); "
                           "cell_dqn: policy_node's pixel-wise DQN")
    parser.add_argument("--timesteps", type=int, default=2000, help="training attempts, one per env step (default 2000)")
    parser.add_argument("--target-shape", default="cube", help="shape rewarded +1 (others -1); '' = untargeted (default cube)")
    parser.add_argument("--object-set", default="mixed", choices=OBJECT_SETS, help="default mixed")
    parser.add_argument("--num-objects", type=int, default=8, help="objects per scene (default 8)")
    parser.add_argument("--max-actions", type=int, default=5, help="attempts per episode (default 5)")
    parser.add_argument("--target-mask", default="none",
                           help="observation target-mask channel: none | truth | identifier:<path> (default none)")
    parser.add_argument("--eval-every", type=int, default=0, help="evaluate every K attempts (default timesteps/4)")
    parser.add_argument("--eval-episodes", type=int, default=20, help="test episodes per run (default 20)")
    parser.add_argument("--eval-runs", type=int, default=3, help="test runs per checkpoint (default 3)")
    parser.add_argument("--seed", type=int, default=0, help="training seed (default 0)")
    parser.add_argument("--out", default="results/baselines", help="CSV / JSON / PNG directory (default results/baselines)")
    parser.add_argument("--model-dir", default="runs/baselines", help="where trained models go (default runs/baselines; '' = not saved)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--retarget", action="store_true", help="targeted: every scene draws its own target")
    parser.add_argument("--random-colours", action="store_true", help="every object a random colour")
    parser.add_argument("--test-seeds", type=int, nargs="*", default=[],
                        help="after training, the targeted test on these seeds (the benchmark's: "
                        f"{' '.join(map(str, DEFAULT_TEST_SEEDS))}); default none: no test")
    parser.add_argument("--test-episodes", type=int, default=50, help="scored episodes per test seed (default 50)")
    parser.add_argument("--test-model", default="",
                        help="cell_dqn: no training, test this network ('targeted' or a path; default '': train)")


def main(args) -> int:
    try:
        config = BaselineConfig(
            algo=args.algo, timesteps=args.timesteps, target_shape=args.target_shape, object_set=args.object_set,
            num_objects=args.num_objects, max_actions=args.max_actions, target_mask=args.target_mask,
            eval_every=args.eval_every, eval_episodes=args.eval_episodes, eval_runs=args.eval_runs, seed=args.seed,
            out=args.out, model_dir=args.model_dir, threads=args.threads, progress=not args.no_progress,
            retarget=args.retarget, random_colours=args.random_colours, test_seeds=tuple(args.test_seeds),
            test_episodes=args.test_episodes, test_model=args.test_model)
    except ValueError as error:  # SeedOverlap among them
        raise SystemExit(f"grasp_cell baselines: {error}") from None
    summary = run_baseline(config)
    if summary["test"]:
        ratio = summary["test"]["summary"]["success_ratio"]
        print(f"{summary['label']} test: success ratio {ratio['mean']} (95 % CI over {ratio['n']} test seeds "
              f"{ratio['ci95']}), chance {summary['test']['chance_random_object']}")
    if config.test_model:
        return 0
    last = summary["checkpoints"][-1]
    ttg = last["time_to_grasp_sim_s_mean"]
    print(f"{summary['label']}: {summary['attempts']} attempts, success {last['success_mean']:.3f} +- "
          f"{last['success_std']:.3f} over {last['runs']} x {last['episodes_per_run']} test episodes, time to grasp "
          f"{'n/a' if ttg is None else f'{ttg:.2f} sim s'}, wall {summary['wall_seconds']:.0f} s -> {config.out}")
    return 0 if all(math.isfinite(c["success_mean"]) for c in summary["checkpoints"]) else 1
