"""What a `grasp_cell baselines` run is: its settings, each algorithm's hyperparameters (every one named,
CleanRL style) and the `GraspCell-v0` env those settings make."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import gymnasium

from grasp_cell import envs  # registers GraspCell-v0
from grasp_cell.envs.grasp_cell_env import IDENTIFIER_PREFIX
from grasp_cell.targeted.scoring import check_disjoint, identifier_seeds
from grasp_sim_node.cell import CellConfig
from policy_node.agent import DQNAgent, shipped_model
from policy_node.shape_identifier import load_identifier

ALGOS = ("dqn", "ddpg", "cell_dqn")
ALGO_LABELS = {"dqn": "DQN", "ddpg": "DDPG", "cell_dqn": "CellDQN"}
EVAL_SEED_BASE = 10_000  # test run r resets with seed EVAL_SEED_BASE + r (the same scenes for every algo)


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
    test_seeds: tuple[int, ...] = ()  # the frozen policy's targeted test after training (grasp_cell.baselines.train)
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
            seed = DQNAgent.read_model_description(shipped_model(self.test_model)).get("training_seed")
            training.update([int(seed)] if seed is not None else [])
        else:
            training.add(self.seed)
            selection.update(EVAL_SEED_BASE + r for r in range(self.eval_runs))
        if self.target_mask.startswith(IDENTIFIER_PREFIX):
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
    """policy_node AgentConfig values, spelt out so the summary records them: the node's defaults when the
    shipped networks were trained (the `small` network), so the env and the nodes run the same learner. Hindsight relabelling is on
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


def test_env_options(config: BaselineConfig) -> dict:
    """The training env's options with the cell's episode end: max_failures failed grasps in a row."""
    return {**env_options(config), "max_actions": CellConfig().max_failures}


def make_env(options: dict):
    return gymnasium.make(envs.ENV_ID, **options)
