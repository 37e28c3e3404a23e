"""The two trainers of `grasp_cell baselines`, each logging every attempt and evaluating the frozen policy at
every checkpoint: SB3's DQN / DDPG through `model.learn`, and policy_node's pixel-wise DQN through the node's
own online loop (decide on s, act, reward, decide on s', learn). Also where a trained model is saved."""

from __future__ import annotations

import os
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
from tqdm import tqdm

from cell_contract.files import temporary_sibling
from policy_node.agent import AgentConfig, DQNAgent
from policy_node.loop import CellLoop
from policy_node.shape_identifier import TargetConditioner

from .actors import CellDQNActor, SB3Actor, cell_loop, cell_observation, execute_pending
from .config import BaselineConfig, CellDQNHyperparameters, SB3DDPGHyperparameters, SB3DQNHyperparameters
from .evaluation import evaluate
from .result_files import ResultWriter


class _Progress:
    """A tqdm bar over training attempts (SB3's own bar needs `rich`, which the cell does not ship)."""

    def __init__(self, total: int, label: str, enabled: bool) -> None:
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
    # imported here: SB3 adds seconds to the start, and the cell's DQN and the test of a trained network never need it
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
