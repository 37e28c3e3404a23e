"""The DQN push/grasp agent (Zeng et al. 2018) with selectable replay, in pure torch: its configuration and
the agent that composes its three parts, acting (`acting.py`), learning (`learning.py`) and checkpoint I/O
(`checkpoint.py`, which also describes the checkpoint and model files).

One step of the online loop, top to bottom:

1. `decide(s)`: Q maps for both primitives and all rotations of s in one batched forward pass; the
   greedy action is the arg-max over valid cells (grasps on object cells, pushes near objects, see
   `valid_masks`); with probability epsilon(step) a random valid action instead (random primitive,
   rotation and cell). The decision also carries max Q(s), the future term of the previous label.
2. The primitive runs; its outcome and the next state s' give the reward (`rewards.compute_reward`).
3. `learn(Transition(s, decision, r, future, s', max Q(s')))`:
   a. label y = r + gamma max Q(s') (y = r without a future term);
   b. one optimizer step on the executed pixel only: Huber(Q(s, a), y), where Q(s, a) is the Q map of
      the executed rotation at (row, col); for a grasp also at the rotation + pi (a parallel-jaw grasp is
      symmetric), as VPG does;
   c. one optimizer step on a replayed minibatch chosen by the replay strategy (`replay.make_sampler`),
      each towards its stored label (or a fresh r + gamma max Q(s') with `replay_relabel`); their
      predictions refresh the surprise used by prioritized replay;
   d. the experience joins the replay memory.

Eval mode: greedy (epsilon 0), `learn` does nothing, the memory is untouched.

The parts are mixins, not objects the agent delegates to: all three read and move the same state (the
network, the optimizer, one RNG whose draws interleave exploration and replay sampling, the memory, the
counters), which one object then holds in one place, where delegates would each need a handle back to it
and the agent a forwarding method for every call (`agent.decide`, `agent.learn`, `DQNAgent.load`). The
parts' public names are re-exported here, where their users import them from.
"""

from __future__ import annotations

from contextlib import nullcontext
from dataclasses import asdict, dataclass

import numpy as np
import torch

from .acting import (
    ActingMixin, Decision, EpsilonSchedule, ThreadChooser, available_cores, resolve_threads, valid_masks,
)
from .checkpoint import (
    ARCHITECTURE_FIELDS, CHECKPOINT_FILE, CHECKPOINT_FORMAT, DEFAULT_MODEL, MODEL_FILE, MODEL_FORMAT, SHIPPED_MODELS,
    SHIPPED_MODELS_DIR, CheckpointError, CheckpointMixin, shipped_model, start_agent,
)
from .actions import NUM_ROTATIONS
from .learning import LearningMixin, LearnStats, PreparedInputs, Transition, executed_pixel_loss
from .network import NetworkConfig, make_network
from .precision import PRECISIONS, resolve_device, resolve_precision
from .payloads import config_from_dict
from .replay import REPLAY_STRATEGIES, ReplayMemory, make_sampler
from .state import input_channels

__all__ = [
    "ARCHITECTURE_FIELDS", "CHECKPOINT_FILE", "CHECKPOINT_FORMAT", "DEFAULT_MODEL", "MODEL_FILE", "MODEL_FORMAT",
    "OPTIMIZERS", "SHIPPED_MODELS", "SHIPPED_MODELS_DIR", "AgentConfig", "CheckpointError", "Decision", "DQNAgent",
    "EpsilonSchedule", "LearnStats", "PreparedInputs", "ThreadChooser", "Transition", "available_cores",
    "executed_pixel_loss", "resolve_threads", "shipped_model", "start_agent", "valid_masks",
]

OPTIMIZERS = ("adam", "sgd")


@dataclass
class AgentConfig:
    """Every hyper-parameter of the agent, named and explicit (CleanRL style)."""

    # network
    # 'narrow' (CPU: the input rotated, the trunk once per rotation at half the channels), 'small' (the same at
    # full width: the default before 'narrow'), 'shared' (the trunk once per state: the fewest GMAC, learns less), or
    # 'large' (GPU); network.NETWORK_PRESETS, results/network-check/ for how they learn
    network: str = "narrow"
    num_rotations: int = NUM_ROTATIONS  # 16 -> 22.5 degree steps
    use_target_mask: bool = False  # extra input channel: the target shape's cells (targeted mode)
    # optimisation
    optimizer: str = "adam"  # 'adam' or 'sgd' (VPG: SGD, momentum 0.9, lr 1e-4)
    lr: float = 3e-4  # chosen with `grasp_cell screen` and the 2000-attempt study (msgs_doc/policy_node.md)
    momentum: float = 0.9  # sgd only
    weight_decay: float = 2e-5
    huber_delta: float = 1.0  # Huber / smooth-L1 threshold
    gamma: float = 0.5  # future discount
    grasp_symmetry: bool = True  # also train a grasp at rotation + pi
    # exploration: epsilon(step) = end + (start - end) exp(-step / decay_steps)
    epsilon_start: float = 0.5
    epsilon_end: float = 0.05
    epsilon_decay_steps: float = 400.0
    # action space
    grasp_only: bool = False  # never push
    mask_empty_cells: bool = True  # grasp only on object cells, push only near objects
    min_object_height: float = 0.01  # m above the table: an object cell
    push_reach_cells: int = 10  # pushes start within this many cells of an object cell
    avoid_radius_cells: int = 4  # decide(avoid=...): half-size of the square skipped around a failed action
    # replay
    replay: str = "tail"  # one of replay.REPLAY_STRATEGIES
    batch_size: int = 8  # experiences replayed per update
    tail_length: int = 64  # the replay tail: the most recent experiences
    tail_fraction: float = 0.5  # tail_prioritized: share of draws from the tail
    priority_exponent: float = 2.0  # prioritized: power law over surprise rank (VPG: 2)
    replay_capacity: int = 10_000
    replay_start: int = 1  # replay once the memory holds this many experiences
    replay_relabel: bool = False  # recompute gamma max Q(s') for replayed samples (costs a forward each)
    # run
    seed: int = 0
    device: str = "auto"  # 'auto' = CUDA when available
    precision: str = "auto"  # 'auto' = bf16 convolutions on CPUs with native bf16 (AMX), else fp32; 'fp32'; 'bf16'
    threads: int = 0  # torch intra-op threads for decisions; 0 = the faster of every core and one (ThreadChooser)
    learn_threads: int = 0  # ... for updates; 0 = every core but one (in the cell the sim runs meanwhile)
    # the update runs the trunk on each executed cell's window (executed_q of the network); False = on the whole
    # maps: the same values and gradients at about 2.5x the time, kept to show that learning did not change
    windowed_update: bool = True

    def __post_init__(self) -> None:
        if self.replay not in REPLAY_STRATEGIES:
            raise ValueError(f"replay must be one of {REPLAY_STRATEGIES}, got {self.replay!r}")
        if self.optimizer not in OPTIMIZERS:
            raise ValueError(f"optimizer must be one of {OPTIMIZERS}, got {self.optimizer!r}")
        if self.num_rotations < 2 or self.num_rotations % 2:
            raise ValueError(f"num_rotations must be even and >= 2, got {self.num_rotations}")
        for name in ("epsilon_start", "epsilon_end", "tail_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.threads < 0 or self.learn_threads < 0:
            raise ValueError("threads and learn_threads must be >= 0 (0 = automatic)")
        if self.lr <= 0 or self.gamma < 0 or self.gamma >= 1 or self.batch_size < 0 or self.tail_length < 1:
            raise ValueError("need lr > 0, 0 <= gamma < 1, batch_size >= 0, tail_length >= 1")
        NetworkConfig.preset(self.network)  # validates the name
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {self.precision!r}")

    def network_config(self) -> NetworkConfig:
        return NetworkConfig.preset(self.network, input_channels(self.use_target_mask), self.num_rotations)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> AgentConfig:
        return config_from_dict(cls, data, "agent")


class DQNAgent(ActingMixin, LearningMixin, CheckpointMixin):
    """Pixel-wise DQN over (primitive, rotation, row, col). See the module docstring."""

    def __init__(self, config: AgentConfig = AgentConfig(), eval_mode: bool = False) -> None:
        self.config = config
        self.eval_mode = bool(eval_mode)
        self.decide_threads, self.learn_threads = resolve_threads(config.threads, config.learn_threads)
        self.thread_chooser = ThreadChooser(self.decide_threads) if config.threads == 0 else None
        self.device = resolve_device(config.device)
        self.compute_dtype = resolve_precision(config.precision, self.device)  # None = fp32
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed)
            net = make_network(config.network_config())
        self.net = net.to(self.device).to(memory_format=torch.channels_last)
        # Decisions read `acting_net`: the trained net itself, or (start_acting_copy) a copy a learner thread
        # refreshes between updates, so a decision never waits on an update nor sees one half applied.
        self.acting_net = self.net
        self._acting_lock = nullcontext()
        self.optimizer = self._make_optimizer()
        self.rng = np.random.Generator(np.random.PCG64(config.seed))
        self.epsilon = EpsilonSchedule(config.epsilon_start, config.epsilon_end, config.epsilon_decay_steps)
        self.sampler = make_sampler(config.replay, config.tail_length, config.tail_fraction, config.priority_exponent)
        self.memory = ReplayMemory(config.replay_capacity)
        self.prepared = PreparedInputs()
        self.steps = 0  # training decisions taken (drives epsilon)
        self.updates = 0  # online optimizer steps
        self.replay_updates = 0  # replay optimizer steps
