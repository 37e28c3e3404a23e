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

Outputs in `out` (each file written to a temporary name and renamed into place, rewritten after every
checkpoint so a stopped run keeps what it measured):

- `success_<algo>.csv`: `algo,ts,#episodes,success`, one row per test run (the paper's format);
- `time_to_grasp_<algo>.csv`: `algo,ts,run,episode,sim_seconds,actions`, one row per successful test
  episode (sim seconds from the settled scene to the settled lift, and attempts used);
- `train_<algo>.csv`: every training attempt (`step,episode,reward,success,lifted,object_shape,actions`);
- `summary.json`: per algorithm: settings, hyperparameters, wall time, and per checkpoint the mean / std
  success ratio over test runs and the mean time to grasp (merged with the other algorithms' entries);
- `success_ratio.png`: success ratio vs training attempts of every algorithm with a CSV in `out`.

Models go to `model_dir` (default runs/baselines, git-ignored), never to `out`.

The targeted test (`test_seeds`): after training, the frozen policy plays `test_episodes` episodes from
`reset(seed=s)` for each test seed s, scored as `grasp_cell targeted-benchmark` scores the nodes' test
(grasp_cell.targeted.scoring: per seed, then the mean over seeds with a Student-t interval). A test episode ends
as it does in the cell: a lift, or the sim's `max_failures` failed grasps in a row, after which the sim would
reset the scene. Unlike the cell, every episode starts on a fresh scene (the env's reset), so the chance rate
is that of a random object of a fresh scene. The test seeds must differ from the training seed and from the
checkpoint evaluation's seeds (refused otherwise). `test_model` (cell_dqn only) skips training and tests a
trained network, e.g. the shipped targeted one, the same way.
"""

from __future__ import annotations

import csv
import json
import math
import os
import platform
import time
from dataclasses import asdict, dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import torch

from cell_contract.files import atomic_savefig, atomic_write_csv, atomic_write_json, temporary_sibling
from cell_contract.shapes import BLOCK_SHAPES, OBJECT_SETS
from grasp_cell.targeted.metrics import Episode
from grasp_cell.targeted.scoring import (DEFAULT_TEST_SEEDS, aggregate, check_disjoint, fresh_scene_chance,
                                         identifier_seeds, seed_scores)

ALGOS = ("dqn", "ddpg", "cell_dqn")
ALGO_LABELS = {"dqn": "DQN", "ddpg": "DDPG", "cell_dqn": "CellDQN"}
SUCCESS_HEADER = ("algo", "ts", "#episodes", "success")
TIME_HEADER = ("algo", "ts", "run", "episode", "sim_seconds", "actions")
TRAIN_HEADER = ("step", "episode", "reward", "success", "lifted", "object_shape", "actions")
EVAL_SEED_BASE = 10_000  # test run r resets with seed EVAL_SEED_BASE + r (the same scenes for every algo)
PLOT_NAME = "success_ratio.png"


# -- settings and hyperparameters (every one named, CleanRL style) ---------------------------------


@dataclass
class BaselineConfig:
    algo: str = "dqn"
    timesteps: int = 2000  # training attempts (env steps)
    target_shape: str = "cube"  # "" = untargeted (reward 1 for any lift)
    object_set: str = "mixed"
    num_objects: int = 8
    max_actions: int = 5  # attempts per episode
    target_mask: str = "none"  # the env's target-mask channel: none | truth | identifier:<path>
    observation_size: int = 64  # SB3 image side; the pixel DQN always sees the full 224 grid
    grid_size: int = 16  # SB3 DQN: coarse cells per side
    num_rotations: int = 8  # SB3 DQN: gripper angles over half a turn
    eval_every: int = 0  # 0 = timesteps // 4
    eval_episodes: int = 20
    eval_runs: int = 3
    seed: int = 0
    out: str = "results/baselines"
    model_dir: str = "runs/baselines"  # "" = do not save the trained model
    threads: int = 1  # torch threads; 1 avoids OpenMP stalls beside the sim on a small machine
    progress: bool = True
    retarget: bool = False  # targeted: every scene draws its own target (the any-target benchmark)
    random_colours: bool = False  # every object a random colour, so colour says nothing about shape
    test_seeds: tuple[int, ...] = ()  # the frozen policy's targeted test after training (module docstring)
    test_episodes: int = 50  # scored episodes per test seed
    test_model: str = ""  # cell_dqn: no training, test this network (a shipped name such as 'targeted', or a path)

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {ALGOS}, got {self.algo!r}")
        if self.timesteps < 1 or self.eval_episodes < 1 or self.eval_runs < 1 or self.eval_every < 0:
            raise ValueError("need timesteps >= 1, eval_episodes >= 1, eval_runs >= 1, eval_every >= 0")
        if self.threads < 1:
            raise ValueError("threads must be >= 1")
        self.test_seeds = tuple(int(s) for s in self.test_seeds)
        if self.test_seeds and (not self.target_shape or self.test_episodes < 1):
            raise ValueError("a targeted test needs a target_shape and test_episodes >= 1")
        if self.test_model and (self.algo != "cell_dqn" or not self.test_seeds):
            raise ValueError("test_model needs algo cell_dqn and test_seeds")
        if self.test_seeds:
            check_disjoint(self.test_seeds, self.recorded_seeds)  # SeedOverlap, a ValueError

    @cached_property  # it reads the model's and the identifier's files: once per config
    def recorded_seeds(self) -> dict[str, list[int]]:
        """The seeds that trained the policy (or the identifier whose mask it sees) or chose anything (the
        checkpoint evaluations, the identifier's held-out scenes): never test seeds."""
        training, selection = set(), set()
        if self.test_model:  # trained elsewhere: the model names its training seed
            from policy_node.agent import DQNAgent, shipped_model

            seed = DQNAgent.read_model_description(shipped_model(self.test_model)).get("training_seed")
            training.update([int(seed)] if seed is not None else [])
        else:
            training.add(self.seed)
            selection.update(EVAL_SEED_BASE + r for r in range(self.eval_runs))
        from grasp_cell.envs.grasp_cell_env import IDENTIFIER_PREFIX

        if self.target_mask.startswith(IDENTIFIER_PREFIX):
            from policy_node.shape_identifier import load_identifier

            from_identifier = identifier_seeds(load_identifier(self.target_mask[len(IDENTIFIER_PREFIX):]).metadata)
            training.update(from_identifier["training"])
            selection.update(from_identifier["selection"])
        return {"training": sorted(training), "selection": sorted(selection)}

    @property
    def checkpoint_every(self) -> int:
        return self.eval_every or max(1, self.timesteps // 4)

    def checkpoints(self) -> list[int]:
        """Training attempts at which the policy is evaluated (always including the last)."""
        points = list(range(self.checkpoint_every, self.timesteps + 1, self.checkpoint_every))
        return points if points and points[-1] == self.timesteps else points + [self.timesteps]


@dataclass
class SB3DQNHyperparameters:
    learning_rate: float = 1e-4
    buffer_size: int = 5000  # holds a whole 2000-attempt run; 64x64x4 uint8 images: ~160 MB with next_obs
    learning_starts: int = 100  # random attempts before the first update (short runs must learn early)
    batch_size: int = 32
    tau: float = 1.0  # hard target updates
    gamma: float = 0.5  # the cell's future discount (policy_node AgentConfig.gamma)
    train_freq: int = 1  # one gradient step per attempt: attempts are the expensive part
    gradient_steps: int = 1
    target_update_interval: int = 100
    exploration_fraction: float = 0.5  # epsilon decays over the first half of training
    exploration_initial_eps: float = 1.0
    exploration_final_eps: float = 0.05
    max_grad_norm: float = 10.0
    optimize_memory_usage: bool = False


@dataclass
class SB3DDPGHyperparameters:
    learning_rate: float = 1e-4  # actor and critic (SB3 uses one rate for both)
    buffer_size: int = 5000
    learning_starts: int = 100
    batch_size: int = 64
    tau: float = 0.005
    gamma: float = 0.5
    train_freq: int = 1
    gradient_steps: int = 1
    action_noise_sigma: float = 0.3  # Gaussian exploration noise on the [-1, 1] actions
    net_arch: list[int] = field(default_factory=lambda: [256, 256])  # MLP heads after NatureCNN
    optimize_memory_usage: bool = False


@dataclass
class CellDQNHyperparameters:
    """policy_node AgentConfig values, spelt out so the summary records them: the node's defaults, which
    trained the shipped networks, so the env and the nodes run the same learner. Hindsight relabelling is on
    whenever the env has an identifier mask, as in the node (its `hindsight` parameter)."""

    network: str = "small"
    num_rotations: int = 16
    lr: float = 3e-4
    gamma: float = 0.5
    epsilon_start: float = 0.5
    epsilon_end: float = 0.05
    epsilon_decay_steps: float = 400.0
    replay: str = "tail"
    batch_size: int = 8
    tail_length: int = 64
    replay_capacity: int = 10_000
    hindsight: bool = True
    # fp32, not the node's 'auto': 'auto' picks bf16 on CPUs with native bf16, and training seeds run on
    # different machines must run the same arithmetic to be compared
    precision: str = "fp32"


# -- episodes and evaluation ------------------------------------------------------------------------


@dataclass
class EpisodeResult:
    success: bool  # target (or, untargeted, any object) lifted
    lifted_other: bool  # a wrong object was lifted (targeted mode)
    sim_seconds: float
    actions: int
    target: str = ""  # the episode's target shape ('' untargeted)
    lifted_shape: str = ""  # '' when nothing was lifted

    def scored(self, index: int, attempts_before: int) -> Episode:
        """The episode as the targeted scoring reads the cell's (grasp_cell.targeted.metrics.Episode)."""
        end = "target" if self.success else "other" if self.lifted_other else "reset"
        return Episode(index=index, target_shape=self.target, end=end, lifted_shape=self.lifted_shape,
                       end_attempt=attempts_before + self.actions, actions=self.actions, grasps=self.actions,
                       rejected=0, sim_s=self.sim_seconds)


class Actor:
    """A policy that plays one env step from the current (obs, info)."""

    def begin_episode(self) -> None:
        pass

    def step(self, env, obs, info):
        raise NotImplementedError


class SB3Actor(Actor):
    def __init__(self, model) -> None:
        self.model = model

    def step(self, env, obs, info):
        action, _ = self.model.predict(obs, deterministic=True)
        return env.step(action)


class CellDQNActor(Actor):
    """The pixel-wise DQN acting greedily through the node's loop (failed actions on an unchanged scene are
    avoided, as in the node); in eval mode the loop learns nothing."""

    def __init__(self, agent) -> None:
        self.agent = agent
        self.loop = self.cell = None

    def begin_episode(self) -> None:
        self.cell = None

    def step(self, env, obs, info):
        from policy_node.loop import CellLoop

        if self.cell is None:
            self.loop, self.cell = cell_loop(self.agent, env), CellLoop(env.unwrapped.grid)
            self.loop.act(self.cell, cell_observation(info))
        return execute_pending(env, self.loop, self.cell)[0]


def play_episode(env, actor: Actor, seed: int | None = None) -> EpisodeResult:
    obs, info = env.reset(seed=seed)
    target = env.unwrapped.target_shape
    actor.begin_episode()
    while True:
        obs, _, terminated, truncated, info = actor.step(env, obs, info)
        if terminated or truncated:
            return EpisodeResult(bool(info["success"]), bool(info["lifted"] and not info["success"]),
                                 float(info["sim_seconds"]), int(info["actions"]), target,
                                 str(info["object_shape"]) if info["lifted"] else "")


def evaluate(env, actor: Actor, episodes: int, runs: int) -> list[list[EpisodeResult]]:
    """`runs` test runs of `episodes` episodes; run r starts from reset(seed=EVAL_SEED_BASE + r)."""
    return [[play_episode(env, actor, EVAL_SEED_BASE + run if episode == 0 else None) for episode in range(episodes)]
            for run in range(runs)]


def targeted_test(env, actor: Actor, seeds, episodes: int, progress: bool = False) -> dict[int, dict]:
    """Per test seed: `episodes` episodes from reset(seed), scored (grasp_cell.targeted.scoring.seed_scores)."""
    from tqdm import tqdm

    per_seed = {}
    with tqdm(total=len(seeds) * episodes, desc="test", unit="episode", disable=not progress, dynamic_ncols=True) as bar:
        for seed in seeds:
            scored, attempts = [], 0
            for index in range(episodes):
                result = play_episode(env, actor, seed if index == 0 else None)
                scored.append(result.scored(index, attempts))
                attempts += result.actions
                bar.update(1)
            per_seed[int(seed)] = seed_scores(scored, episodes)
    return per_seed


def test_env_options(config: BaselineConfig) -> dict:
    """The training env's options with the cell's episode end: max_failures failed grasps in a row."""
    from grasp_sim_node.cell import CellConfig

    return {**env_options(config), "max_actions": CellConfig().max_failures}


def test_document(config: BaselineConfig, per_seed: dict[int, dict], wall_s: float) -> dict:
    from grasp_sim_node.objects import TARGET_SHAPES_OF_SET

    shapes = TARGET_SHAPES_OF_SET.get(config.object_set, BLOCK_SHAPES)
    return {
        "what": "targeted test in GraspCell-v0: the frozen policy, a fresh scene per episode"
                + (", every object a random colour" if config.random_colours else ""),
        "episodes_per_seed": config.test_episodes, "max_actions": test_env_options(config)["max_actions"],
        "seeds": {"test": list(config.test_seeds), **config.recorded_seeds},
        "model": config.test_model or None,
        "per_seed": {str(k): v for k, v in per_seed.items()},
        "summary": aggregate(per_seed),
        "chance_random_object": fresh_scene_chance(config.num_objects, len(shapes)),
        "wall_s": round(wall_s, 1),
    }


# -- the pixel-wise DQN on the env ------------------------------------------------------------------


def cell_observation(info: dict):
    """policy_node Observation of an env info (full-resolution heightmaps, NaN = empty, optional mask)."""
    from policy_node.state import Observation

    from grasp_cell.envs.grasp_cell_env import frame_from_info

    frame = frame_from_info(info)
    return Observation(frame.color, frame.depth, frame.target_mask)


def cell_loop(agent, env):
    """policy_node's online loop over `agent`, judging rewards by the env's reward settings."""
    from policy_node.loop import OnlineLoop

    return OnlineLoop(agent, reward_config=env.unwrapped.reward_config)


def execute_pending(env, loop, cell, act: bool = True):
    """Execute the cell's pending command (its world pose, as the node sends it) through the env's
    world-action step and complete it in the loop: (the env's step result, the loop's Step). The next
    decision is made on s' unless the episode ended or `act` is False; the update is left to loop.learn."""
    target = env.unwrapped.target_shape  # the attempt's (a reset may draw the next scene's)
    x, y, z, yaw = cell.pending.pose
    result = env.unwrapped.step_world(cell.pending.decision.primitive, x, y, yaw, z=z)
    _, _, terminated, truncated, info = result
    step = loop.conclude(cell, env.unwrapped.last_outcome, cell_observation(info), target,
                         act=act and not (terminated or truncated))
    return result, step


# -- output files ------------------------------------------------------------------------------------


def checkpoint_summary(ts: int, results: list[list[EpisodeResult]]) -> dict:
    ratios = [sum(e.success for e in run) / len(run) for run in results]
    successes = [e for run in results for e in run if e.success]
    wrong = [e for run in results for e in run if e.lifted_other]
    return {
        "ts": ts,
        "runs": len(results),
        "episodes_per_run": len(results[0]),
        "success_ratios": ratios,
        "success_mean": float(np.mean(ratios)),
        "success_std": float(np.std(ratios)),
        "wrong_object_ratio": len(wrong) / sum(len(run) for run in results),
        "successful_episodes": len(successes),
        "time_to_grasp_sim_s_mean": float(np.mean([e.sim_seconds for e in successes])) if successes else None,
        "actions_per_grasp_mean": float(np.mean([e.actions for e in successes])) if successes else None,
    }


class ResultWriter:
    """Collects checkpoints and training attempts, rewrites every output file at each checkpoint."""

    def __init__(self, config: BaselineConfig, hyperparameters: dict, env_options: dict) -> None:
        self.config = config
        self.label = ALGO_LABELS[config.algo]
        self.out = Path(config.out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.hyperparameters = hyperparameters
        self.env_options = env_options
        self.success_rows: list[tuple] = []
        self.time_rows: list[tuple] = []
        self.train_rows: list[tuple] = []
        self.checkpoints: list[dict] = []
        self.started = time.perf_counter()
        self.eval_seconds = 0.0
        self.train_episodes = 0
        self.gradient_updates = 0  # set by the trainer: optimizer steps taken (0 = it never learnt)
        self.test: dict | None = None  # the targeted test's document, once it ran

    def record_attempt(self, step: int, reward: float, info: dict, episode_over: bool) -> None:
        self.train_rows.append((step, self.train_episodes, reward, int(info["success"]), int(info["lifted"]),
                                info["object_shape"], info["actions"]))
        self.train_episodes += int(episode_over)

    def record_checkpoint(self, ts: int, results: list[list[EpisodeResult]], eval_seconds: float) -> dict:
        self.eval_seconds += eval_seconds
        for run, episodes in enumerate(results):
            self.success_rows.append((self.label, ts, len(episodes), round(sum(e.success for e in episodes) / len(episodes), 4)))
            for index, e in enumerate(episodes):
                if e.success:
                    self.time_rows.append((self.label, ts, run, index, round(e.sim_seconds, 4), e.actions))
        summary = checkpoint_summary(ts, results)
        self.checkpoints.append(summary)
        self.flush()
        return summary

    def flush(self) -> None:
        from policy_node.network import cpu_has_native_bf16

        algo = self.config.algo
        atomic_write_csv(self.out / f"success_{algo}.csv", SUCCESS_HEADER, self.success_rows)
        atomic_write_csv(self.out / f"time_to_grasp_{algo}.csv", TIME_HEADER, self.time_rows)
        atomic_write_csv(self.out / f"train_{algo}.csv", TRAIN_HEADER, self.train_rows)
        summary_path = self.out / "summary.json"
        summary = {}
        if summary_path.is_file():
            try:
                summary = json.loads(summary_path.read_text())
            except ValueError:
                summary = {}  # a foreign or broken file is replaced, not merged
        wall = time.perf_counter() - self.started
        train_lifts = [row for row in self.train_rows if row[4]]
        summary[algo] = {
            "label": self.label,
            "config": asdict(self.config),
            "env": self.env_options,
            "hyperparameters": self.hyperparameters,
            "attempts": len(self.train_rows),
            "train_episodes": self.train_episodes,
            "train_target_lifts": sum(row[3] for row in self.train_rows),
            "train_wrong_lifts": sum(1 for row in train_lifts if not row[3]),
            "gradient_updates": int(self.gradient_updates),
            "wall_seconds": round(wall, 1),
            "eval_wall_seconds": round(self.eval_seconds, 1),
            "machine": {"cores": os.cpu_count(), "torch_threads": self.config.threads, "python": platform.python_version(),
                        "torch": torch.__version__, "cpu_native_bf16": cpu_has_native_bf16()},
            "checkpoints": self.checkpoints,
            "test": self.test,
        }
        atomic_write_json(summary_path, summary, sort_keys=True)
        plot_success_ratio(self.out)


def read_success_csvs(out: Path) -> dict[str, dict[int, list[float]]]:
    """algo label -> ts -> success ratios of the test runs, from every success_*.csv in `out`."""
    curves: dict[str, dict[int, list[float]]] = {}
    for path in sorted(Path(out).glob("success_*.csv")):
        with open(path, newline="") as handle:
            for row in csv.DictReader(handle):
                curves.setdefault(row["algo"], {}).setdefault(int(row["ts"]), []).append(float(row["success"]))
    return curves


def plot_success_ratio(out: Path) -> Path | None:
    """Success ratio (mean +- std over test runs) vs training attempts, every algorithm side by side."""
    curves = read_success_csvs(out)
    if not curves:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(7, 4), dpi=110)
    all_ts = sorted({ts for curve in curves.values() for ts in curve})
    spacing = min(np.diff(all_ts)) if len(all_ts) > 1 else max(all_ts[0], 1)
    offset_step = 0.06 * spacing  # nudge the algorithms apart so their error bars do not overlap
    for k, (label, curve) in enumerate(sorted(curves.items())):
        ts = np.array(sorted(curve), dtype=float)
        means = np.array([np.mean(curve[t]) for t in sorted(curve)])
        stds = np.array([np.std(curve[t]) for t in sorted(curve)])
        shift = (k - (len(curves) - 1) / 2) * offset_step
        axes.errorbar(ts + shift, means, yerr=stds, marker="o", capsize=3, label=label)
    axes.set_xlabel("training attempts (env steps)")
    axes.set_ylabel("success ratio (target lifted / test episodes)")
    axes.set_ylim(-0.02, 1.02)
    axes.grid(alpha=0.3)
    axes.set_title("GraspCell-v0: average success ratio vs timesteps")
    axes.legend(loc="best")
    figure.tight_layout()
    png = Path(out) / PLOT_NAME
    atomic_savefig(figure, png)
    plt.close(figure)
    return png


# -- training ----------------------------------------------------------------------------------------


def env_options(config: BaselineConfig) -> dict:
    """GraspCell-v0 options of an algorithm: its action type and observation size."""
    options = {
        "reward": "targeted" if config.target_shape else "grasp",
        "target_shape": config.target_shape or "cube",
        "object_set": config.object_set,
        "num_objects": config.num_objects,
        "max_actions": config.max_actions,
        "target_mask": config.target_mask,
        "action_type": "continuous" if config.algo == "ddpg" else "discrete",
        "observation_size": config.observation_size,
        "grid_size": config.grid_size,
        "num_rotations": config.num_rotations,
        "retarget_each_scene": config.retarget,
        "random_colours": config.random_colours,
    }
    if config.algo == "cell_dqn":
        options["observation_size"] = 224  # it reads the full heightmaps from info; no resize work
    return options


def make_env(options: dict):
    import gymnasium

    from grasp_cell import envs  # noqa: F401  (registers GraspCell-v0)

    return gymnasium.make(envs.ENV_ID, **options)


class _Progress:
    """A tqdm bar over training attempts (SB3's own bar needs `rich`, which the cell does not ship)."""

    def __init__(self, total: int, label: str, enabled: bool) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=total, desc=label, unit="attempt", disable=not enabled, dynamic_ncols=True)
        self.lifts = 0
        self.targets = 0

    def update(self, info: dict) -> None:
        self.lifts += int(info["lifted"])
        self.targets += int(info["success"])
        self.bar.update(1)
        if self.bar.n % 10 == 0:
            self.bar.set_postfix(target=self.targets, lifted=self.lifts, refresh=False)

    def close(self) -> None:
        self.bar.close()


def train_sb3(config: BaselineConfig, writer: ResultWriter, train_env, eval_env, hp=None):
    from stable_baselines3 import DDPG, DQN
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.noise import NormalActionNoise

    if config.algo == "dqn":
        hp = hp or SB3DQNHyperparameters()
        model = DQN("CnnPolicy", train_env, learning_rate=hp.learning_rate, buffer_size=hp.buffer_size,
                    learning_starts=hp.learning_starts, batch_size=hp.batch_size, tau=hp.tau, gamma=hp.gamma,
                    train_freq=hp.train_freq, gradient_steps=hp.gradient_steps,
                    target_update_interval=hp.target_update_interval, exploration_fraction=hp.exploration_fraction,
                    exploration_initial_eps=hp.exploration_initial_eps,
                    exploration_final_eps=hp.exploration_final_eps, max_grad_norm=hp.max_grad_norm,
                    optimize_memory_usage=hp.optimize_memory_usage, seed=config.seed, device="auto", verbose=0)
    else:
        hp = hp or SB3DDPGHyperparameters()
        dims = train_env.action_space.shape[0]
        noise = NormalActionNoise(np.zeros(dims), hp.action_noise_sigma * np.ones(dims))
        model = DDPG("CnnPolicy", train_env, learning_rate=hp.learning_rate, buffer_size=hp.buffer_size,
                     learning_starts=hp.learning_starts, batch_size=hp.batch_size, tau=hp.tau, gamma=hp.gamma,
                     train_freq=hp.train_freq, gradient_steps=hp.gradient_steps, action_noise=noise,
                     policy_kwargs={"net_arch": list(hp.net_arch)},
                     optimize_memory_usage=hp.optimize_memory_usage, seed=config.seed, device="auto", verbose=0)
    # the run's own tables (writer) are its record; SB3's default logger would only leave an empty
    # tempdir/SB3-<time> folder behind on every run (with verbose=0 and no log_interval it writes nothing)
    model.set_logger(Logger(folder=None, output_formats=[]))
    writer.hyperparameters = asdict(hp)
    checkpoints = set(config.checkpoints())
    progress = _Progress(config.timesteps, writer.label, config.progress)

    class CheckpointCallback(BaseCallback):
        """Logs each attempt; evaluates the frozen policy at every checkpoint."""

        def _on_step(self) -> bool:
            info = self.locals["infos"][0]
            done = bool(self.locals["dones"][0])
            writer.record_attempt(self.num_timesteps, float(self.locals["rewards"][0]), info, done)
            progress.update(info)
            if self.num_timesteps in checkpoints:
                start = time.perf_counter()
                results = evaluate(eval_env, SB3Actor(self.model), config.eval_episodes, config.eval_runs)
                summary = writer.record_checkpoint(self.num_timesteps, results, time.perf_counter() - start)
                progress.bar.write(f"{writer.label} ts={self.num_timesteps}: success {summary['success_mean']:.3f} "
                                   f"+- {summary['success_std']:.3f}")
            return True

    try:
        model.learn(total_timesteps=config.timesteps, callback=CheckpointCallback(), log_interval=None)
    finally:
        progress.close()
        writer.gradient_updates = model._n_updates  # SB3 counts its own gradient steps
    return model


def train_cell_dqn(config: BaselineConfig, writer: ResultWriter, train_env, eval_env, hp=None):
    """The node's learning loop (policy_node.loop) on the env: decide on s, act, reward, decide on s', learn."""
    from policy_node.agent import AgentConfig, DQNAgent
    from policy_node.loop import CellLoop

    hp = hp or CellDQNHyperparameters()
    writer.hyperparameters = asdict(hp)
    agent = DQNAgent(AgentConfig(
        network=hp.network, num_rotations=hp.num_rotations, lr=hp.lr, gamma=hp.gamma,
        epsilon_start=hp.epsilon_start, epsilon_end=hp.epsilon_end, epsilon_decay_steps=hp.epsilon_decay_steps,
        replay=hp.replay, batch_size=hp.batch_size, tail_length=hp.tail_length, replay_capacity=hp.replay_capacity,
        use_target_mask=config.target_mask != "none", grasp_only="push" not in train_env.unwrapped.primitives,
        precision=hp.precision, seed=config.seed, threads=config.threads, learn_threads=config.threads))
    checkpoints = set(config.checkpoints())
    progress = _Progress(config.timesteps, writer.label, config.progress)
    loop, cell = cell_loop(agent, train_env), CellLoop(train_env.unwrapped.grid)
    identifier = train_env.unwrapped.identifier
    if hp.hindsight and identifier is not None:  # as policy_node does with an identifier (loop.hindsight_transition)
        from policy_node.shape_identifier import TargetConditioner

        loop.relabel = TargetConditioner(True, identifier).relabel
    _, info = train_env.reset(seed=config.seed)
    loop.act(cell, cell_observation(info))
    try:
        for step in range(1, config.timesteps + 1):
            (_, reward, terminated, truncated, info), done = execute_pending(train_env, loop, cell)
            loop.learn(done)
            episode_over = terminated or truncated
            writer.record_attempt(step, reward, info, episode_over)
            progress.update(info)
            if episode_over:  # a new scene: no failed action to avoid on it
                _, info = train_env.reset()
                loop.restart(cell, cell_observation(info))
            if step in checkpoints:
                start = time.perf_counter()
                agent.eval_mode = True  # greedy, no learning, no epsilon steps
                try:
                    results = evaluate(eval_env, CellDQNActor(agent), config.eval_episodes, config.eval_runs)
                finally:
                    agent.eval_mode = False
                summary = writer.record_checkpoint(step, results, time.perf_counter() - start)
                progress.bar.write(f"{writer.label} ts={step}: success {summary['success_mean']:.3f} "
                                   f"+- {summary['success_std']:.3f}")
    finally:
        progress.close()
        writer.gradient_updates = agent.updates + agent.replay_updates
    return agent


def save_model(config: BaselineConfig, model) -> Path | None:
    if not config.model_dir:
        return None
    directory = Path(config.model_dir) / f"{config.algo}-seed{config.seed}"
    directory.mkdir(parents=True, exist_ok=True)
    if config.algo == "cell_dqn":
        return model.save(directory)
    path = directory / "model.zip"
    temporary = temporary_sibling(path)
    model.save(temporary)  # SB3 writes a zip; rename it into place so a crash leaves no half file
    os.replace(temporary, path)
    return path


def run_baseline(config: BaselineConfig, hyperparameters=None) -> dict:
    """Train one algorithm for config.timesteps attempts with checkpoint evaluations; returns its summary.

    `hyperparameters`: an SB3DQNHyperparameters / SB3DDPGHyperparameters / CellDQNHyperparameters matching
    config.algo (None = the defaults above)."""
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
    return json.loads((Path(config.out) / "summary.json").read_text())[config.algo]


def load_network(name: str, threads: int):
    """A trained pixel-wise DQN (a shipped model's name or a checkpoint / model path), frozen."""
    from dataclasses import replace as with_values

    from policy_node.agent import AgentConfig, DQNAgent, shipped_model

    stored = DQNAgent.read_checkpoint(shipped_model(name))["config"]
    config = with_values(AgentConfig.from_dict(stored), threads=threads, learn_threads=threads)
    agent, _ = DQNAgent.load(shipped_model(name), config, eval_mode=True)
    return agent


def frozen_actor(config: BaselineConfig, model) -> Actor:
    if config.algo != "cell_dqn":
        return SB3Actor(model)
    model.eval_mode = True  # greedy, no learning
    return CellDQNActor(model)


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
