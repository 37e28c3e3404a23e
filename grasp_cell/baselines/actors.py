"""The policies that play `GraspCell-v0` one env step at a time: an SB3 model, or policy_node's pixel-wise DQN
driven through the node's own online loop (world poses through the env's `step_world`)."""

from __future__ import annotations

from dataclasses import replace as with_values

from grasp_cell.envs.grasp_cell_env import frame_from_info
from policy_node.agent import AgentConfig, DQNAgent, shipped_model
from policy_node.loop import CellLoop, OnlineLoop
from policy_node.state import Observation

from .config import BaselineConfig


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
        if self.cell is None:
            self.loop, self.cell = cell_loop(self.agent, env), CellLoop(env.unwrapped.grid)
            self.loop.act(self.cell, cell_observation(info))
        return execute_pending(env, self.loop, self.cell)[0]


def cell_observation(info: dict):
    """policy_node Observation of an env info (full-resolution heightmaps, NaN = empty, optional mask)."""
    frame = frame_from_info(info)
    return Observation(frame.color, frame.depth, frame.target_mask)


def cell_loop(agent, env):
    """policy_node's online loop over `agent`, judging rewards by the env's reward settings."""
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


def load_network(name: str, threads: int):
    """A trained pixel-wise DQN (a shipped model's name or a checkpoint / model path), frozen."""
    stored = DQNAgent.read_checkpoint(shipped_model(name))["config"]
    config = with_values(AgentConfig.from_dict(stored), threads=threads, learn_threads=threads)
    agent, _ = DQNAgent.load(shipped_model(name), config, eval_mode=True)
    return agent


def frozen_actor(config: BaselineConfig, model) -> Actor:
    if config.algo != "cell_dqn":
        return SB3Actor(model)
    model.eval_mode = True  # greedy, no learning
    return CellDQNActor(model)
