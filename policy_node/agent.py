"""The DQN push/grasp agent (Zeng et al. 2018) with selectable replay, in pure torch: the agent that composes
its three parts, acting (`acting.py`), learning (`learning.py`) and checkpoint I/O (`checkpoint.py`, which also
describes the checkpoint and model files), over one configuration (`agent_config.py`), and the agent a run
starts with (`start_agent`).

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
from pathlib import Path

import numpy as np
import torch

from .acting import (
    ActingMixin, Decision, EpsilonSchedule, ThreadChooser, available_cores, resolve_threads, valid_masks,
)
from .agent_config import OPTIMIZERS, AgentConfig
from .checkpoint import (
    ARCHITECTURE_FIELDS, CHECKPOINT_FILE, CHECKPOINT_FORMAT, DEFAULT_MODEL, MODEL_FILE, MODEL_FORMAT, SHIPPED_MODELS,
    SHIPPED_MODELS_DIR, CheckpointError, CheckpointMixin, shipped_model, start_source,
)
from .learning import LearningMixin, LearnStats, PreparedInputs, Transition, executed_pixel_loss
from .network_factory import make_network
from .precision import resolve_device, resolve_precision
from .replay import ReplayMemory, make_sampler

__all__ = [
    "ARCHITECTURE_FIELDS", "CHECKPOINT_FILE", "CHECKPOINT_FORMAT", "DEFAULT_MODEL", "MODEL_FILE", "MODEL_FORMAT",
    "OPTIMIZERS", "SHIPPED_MODELS", "SHIPPED_MODELS_DIR", "AgentConfig", "CheckpointError", "Decision", "DQNAgent",
    "EpsilonSchedule", "LearnStats", "PreparedInputs", "ThreadChooser", "Transition", "available_cores",
    "executed_pixel_loss", "resolve_threads", "shipped_model", "start_agent", "valid_masks",
]
_DEFAULT_CONFIG = AgentConfig()


class DQNAgent(ActingMixin, LearningMixin, CheckpointMixin):
    """Pixel-wise DQN over (primitive, rotation, row, col). See the module docstring."""

    def __init__(self, config: AgentConfig = _DEFAULT_CONFIG, eval_mode: bool = False) -> None:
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


def start_agent(config: AgentConfig, checkpoint_dir: Path, resume: bool, init_checkpoint: str,
                logger) -> tuple[DQNAgent, dict]:
    """The agent a run starts with, and the run state its checkpoint carried: the run's own checkpoint
    when resuming, else `init_checkpoint` (a shipped model's name or a path: network only, no run state),
    else a fresh agent. A checkpoint that does not load raises CheckpointError, naming it."""
    source = start_source(checkpoint_dir, resume, init_checkpoint)
    if source is None and resume:
        logger.warn(f"resume requested but {checkpoint_dir} holds no checkpoint: starting fresh")
    if source is None:
        return DQNAgent(config), {}
    try:
        # the network is the checkpoint's: the `network` setting chooses a fresh agent's (a model trained with
        # another preset, e.g. before the default changed, still starts)
        agent, extra = DQNAgent.load(source, config, stored_network=True)
    except CheckpointError as error:
        raise CheckpointError(f"cannot start from {source}: {error}") from None
    if agent.config.network != config.network:
        logger.info(f"{source} holds a {agent.config.network!r} network: using it ({config.network!r} is for fresh "
                    "agents)")
    logger.info(f"loaded checkpoint {source} (step {agent.steps}, {len(agent.memory)} experiences)")
    return agent, (extra if source == checkpoint_dir else {})
