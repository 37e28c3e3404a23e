"""The DQN push/grasp agent (Zeng et al. 2018) with selectable replay, in pure torch.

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

Checkpoints (`save` / `load`): a directory with `agent.pt` (network, optimizer, counters, RNG, config;
read back with torch.load(weights_only=True)) and the replay file it names (`replay-<n>.npz`).
Each file is written to a temporary name and renamed into place, the replay first, so the directory
always holds a consistent pair; older replay files are removed afterwards.

Models (`export_model`; `load` reads them too): the network alone, for shipping a trained policy, e.g.
models/default/policy.pt: config, fp32 weights, counters and a free-form JSON description; no optimizer and no
replay memory. An agent loaded from a model starts with an empty memory and a fresh optimizer.
"""

from __future__ import annotations

import copy
import json
import math
import os
import threading
import time
import weakref
from collections import OrderedDict
from contextlib import contextmanager, nullcontext
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from cell_contract.files import atomic_write, remove_stale_temporaries
from cell_contract.names import PRIMITIVES

from .geometry import GRASP, PUSH, NUM_ROTATIONS, symmetric_rotation
from .network import PRECISIONS, NetworkConfig, PixelQNetwork, autocast, resolve_device, resolve_precision
from .payloads import config_from_dict, load_payload
from .replay import DECODE_CACHE_STATES, REPLAY_STRATEGIES, ReplayFormatError, ReplayMemory, make_sampler
from .rewards import label as dqn_label
from .state import Observation, batch_inputs, input_channels

CHECKPOINT_FORMAT = "grasp_cell.policy/1"
CHECKPOINT_FILE = "agent.pt"
MODEL_FORMAT = "grasp_cell.policy-network/1"
MODEL_FILE = "policy.pt"
OPTIMIZERS = ("adam", "sgd")

# The trained networks shipped with the repository (`grasp_cell evaluate --model default`, `--model targeted`)
SHIPPED_MODELS_DIR = Path(__file__).resolve().parents[1] / "models"
SHIPPED_MODELS = ("default", "targeted")
DEFAULT_MODEL = SHIPPED_MODELS_DIR / "default"


def shipped_model(name: str | os.PathLike) -> Path:
    """A shipped model's name ('default', 'targeted') -> its directory under models/; any other name is a
    path (~ expanded)."""
    return SHIPPED_MODELS_DIR / str(name) if str(name) in SHIPPED_MODELS else Path(name).expanduser()


def start_agent(config: AgentConfig, checkpoint_dir: Path, resume: bool, init_checkpoint: str,
                logger) -> tuple[DQNAgent, dict]:
    """The agent a run starts with, and the run state its checkpoint carried: the run's own checkpoint
    when resuming, else `init_checkpoint` (a shipped model's name or a path: network only, no run state),
    else a fresh agent. A checkpoint that does not load raises CheckpointError, naming it."""
    source = None
    if resume and (checkpoint_dir / "agent.pt").is_file():
        source = checkpoint_dir
    elif init_checkpoint:
        source = shipped_model(init_checkpoint)
    elif resume:
        logger.warn(f"resume requested but {checkpoint_dir} holds no checkpoint: starting fresh")
    if source is None:
        return DQNAgent(config), {}
    try:
        agent, extra = DQNAgent.load(source, config)
    except CheckpointError as error:
        raise CheckpointError(f"cannot start from {source}: {error}") from None
    logger.info(f"loaded checkpoint {source} (step {agent.steps}, {len(agent.memory)} experiences)")
    return agent, (extra if source == checkpoint_dir else {})


# Fields that define the network's shape: a checkpoint only loads into an agent that agrees on them.
ARCHITECTURE_FIELDS = ("network", "num_rotations", "use_target_mask")


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupt, truncated, foreign or incompatible with this agent."""


@dataclass
class AgentConfig:
    """Every hyper-parameter of the agent, named and explicit (CleanRL style)."""

    # network
    network: str = "small"  # 'small' (CPU, <= 100 ms per decision on 2 threads) or 'large' (GPU)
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
    # the update runs the trunk on each executed cell's window (PixelQNetwork.executed_q); False = on the whole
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


@dataclass(frozen=True)
class EpsilonSchedule:
    """epsilon(step) = end + (start - end) * exp(-step / decay_steps); decay_steps 0 -> always `end`."""

    start: float
    end: float
    decay_steps: float

    def __call__(self, step: int) -> float:
        if self.decay_steps <= 0:
            return self.end
        return self.end + (self.start - self.end) * math.exp(-step / self.decay_steps)


@dataclass
class Decision:
    """The chosen action and what the agent knew when choosing it."""

    primitive: str  # 'grasp' or 'push'
    rotation: int
    row: int
    col: int
    q_value: float  # Q(s, a) of the chosen action
    max_q: float  # max over valid actions of Q(s, .): the future term of the previous action's label
    explored: bool  # epsilon-random rather than greedy
    epsilon: float
    decision_ms: float
    q_maps: torch.Tensor | None = field(default=None, repr=False)  # (2, R, H, W), channel = PRIMITIVES

    @property
    def primitive_index(self) -> int:
        return PRIMITIVES.index(self.primitive)

    def q_map(self) -> np.ndarray:
        """The chosen primitive's Q map at the chosen rotation, (H, W) float32."""
        if self.q_maps is None:
            raise ValueError("decision carries no Q maps")
        return self.q_maps[self.primitive_index, self.rotation].float().cpu().numpy()


@dataclass
class Transition:
    """(s, a, r, s') as the agent learns from it."""

    state: Observation
    decision: Decision
    reward: float
    future: bool  # whether the label gets gamma * max Q(s')
    next_state: Observation | None = None
    next_value: float = 0.0  # max Q(s'), usually the next decision's max_q
    scene_reset: bool = False


@dataclass
class LearnStats:
    label: float
    loss: float  # Huber loss of the online step (before the step)
    replay_loss: float  # mean Huber loss of the replayed minibatch (nan when none)
    replayed: int  # experiences replayed
    update_ms: float
    replay_size: int


def available_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def resolve_threads(threads: int, learn_threads: int) -> tuple[int, int]:
    """(decision, learning) torch thread counts; 0 = automatic (see AgentConfig).

    Why two: an update overlaps the sim's next primitive, and an OpenMP team that shares a core with a
    busy process stalls at every barrier (measured here on 2 cores beside one busy process: update
    742 ms on 2 threads vs 92 ms on 1); the decision runs while the sim waits for it, so it gets them all.
    """
    cores = available_cores()
    return (threads if threads > 0 else cores), (learn_threads if learn_threads > 0 else max(1, cores - 1))


class ThreadChooser:
    """The decision's torch thread count when it is automatic: the faster of every core and one, by a
    running mean of each, the slower one re-timed every `probe_every` decisions.

    Why: the decision runs while the sim waits for it, so unloaded it gets every core (35 vs ~60 ms); but on
    a machine that other work oversubscribes, an OpenMP team whose second thread is descheduled stalls at
    every barrier (measured beside other cells: 2.2 s on 2 threads, 0.7 s on 1). The Q maps are the same
    bit for bit on either count (test_policy_agent), so the choice changes nothing but the time.
    """

    def __init__(self, cores: int, probe_every: int = 25, smoothing: float = 0.3) -> None:
        self.options = (cores, 1) if cores > 1 else (1,)
        self.probe_every = probe_every
        self.smoothing = smoothing
        self.mean_ms: dict[int, float] = {}
        self.decisions = 0

    def choose(self) -> int:
        self.decisions += 1
        untried = [count for count in self.options if count not in self.mean_ms]
        if untried:
            return untried[0]
        best = min(self.options, key=self.mean_ms.__getitem__)
        if len(self.options) > 1 and self.decisions % self.probe_every == 0:
            return next(count for count in self.options if count != best)
        return best

    def best(self) -> int:
        """The faster count so far (every core until both are timed), without counting a decision."""
        if len(self.mean_ms) < len(self.options):
            return self.options[0]
        return min(self.options, key=self.mean_ms.__getitem__)

    def record(self, threads: int, ms: float) -> None:
        previous = self.mean_ms.get(threads)
        self.mean_ms[threads] = ms if previous is None else (1 - self.smoothing) * previous + self.smoothing * ms


class PreparedInputs:
    """Network inputs already prepared (normalised, downsampled, padded: PixelQNetwork.prepare), by observation
    object, the most recent `capacity`.

    Why: the replay tail replays the same decoded states (ReplayMemory keeps them) again and again, and
    preparing the ~9 states of one update took a tenth of its CPU time. An observation is immutable and the
    network's preparation depends only on its config, so a kept input is exactly a fresh one. Entries hold
    the observation weakly and are checked against it, so an id reused by a new object is never mistaken,
    and an entry goes when its observation does (the replay memory dropped it from its decoded states).
    """

    def __init__(self, capacity: int = DECODE_CACHE_STATES) -> None:
        self.capacity = capacity
        self._items: OrderedDict[int, tuple[weakref.ref, object]] = OrderedDict()

    def __len__(self) -> int:
        return len(self._items)

    def _forget(self, key: int, ref: weakref.ref) -> None:
        """An observation was freed: drop its input now (not when it ages out), unless the id was reused."""
        item = self._items.get(key)
        if item is not None and item[0] is ref:
            del self._items[key]

    def get(self, obs: Observation, make):
        """make(obs), or the value kept from an earlier call for the same object."""
        key = id(obs)
        item = self._items.get(key)
        if item is not None and item[0]() is obs:
            self._items.move_to_end(key)
            return item[1]
        value = make(obs)
        self._items[key] = (weakref.ref(obs, lambda ref, key=key: self._forget(key, ref)), value)
        self._items.move_to_end(key)
        while len(self._items) > self.capacity:
            self._items.popitem(last=False)
        return value


def _use_threads(count: int) -> None:
    if torch.get_num_threads() != count:
        torch.set_num_threads(count)  # ~0.1 ms


def executed_pixel_loss(q: torch.Tensor, primitives: torch.Tensor, labels: torch.Tensor,
                        huber_delta: float = 1.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean Huber loss between Q of each sample's executed primitive and its label.

    q is (N, primitives): Q at each sample's executed cell and rotation (PixelQNetwork.executed_q); every
    other pixel gets no gradient (VPG trains only the executed pixel), nor does the other primitive.
    Returns (loss, the N predictions).
    """
    predicted = q[torch.arange(q.shape[0], device=q.device), primitives]
    return F.smooth_l1_loss(predicted, labels.to(predicted.dtype), beta=huber_delta), predicted


def valid_masks(depth: np.ndarray, cfg: AgentConfig) -> np.ndarray:
    """(2, H, W) bool: where each primitive may act (channel order PRIMITIVES).

    Grasps on object cells (height > min_object_height), pushes within push_reach_cells of one. When the
    heightmap shows no object, everything is allowed (the scene may be empty or the threshold too high).
    """
    height = np.nan_to_num(depth, nan=0.0)
    masks = np.ones((2,) + depth.shape, dtype=bool)
    if cfg.mask_empty_cells:
        objects = height > cfg.min_object_height
        if objects.any():
            masks[GRASP] = objects
            r = int(cfg.push_reach_cells)
            kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
            masks[PUSH] = cv2.dilate(objects.astype(np.uint8), kernel) > 0
    if cfg.grasp_only:
        masks[PUSH] = False
    return masks


class DQNAgent:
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
            net = PixelQNetwork(config.network_config())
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

    def _make_optimizer(self) -> torch.optim.Optimizer:
        cfg = self.config
        if cfg.optimizer == "sgd":
            return torch.optim.SGD(self.net.parameters(), lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay)
        return torch.optim.Adam(self.net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)

    # -- acting ------------------------------------------------------------------------------------

    def current_epsilon(self) -> float:
        return 0.0 if self.eval_mode else self.epsilon(self.steps)

    def _input(self, observations) -> torch.Tensor:
        return batch_inputs(observations, self.config.use_target_mask).to(self.device)

    def start_acting_copy(self) -> None:
        """Decide with a copy of the network from now on; `sync_acting` brings it up to date."""
        self.acting_net = copy.deepcopy(self.net).eval()
        for parameter in self.acting_net.parameters():
            parameter.requires_grad_(False)
        self._acting_lock = threading.Lock()

    @torch.no_grad()
    def sync_acting(self) -> None:
        """Copy the trained weights into the acting copy (a few ms; no-op without a copy)."""
        if self.acting_net is self.net:
            return
        with self._acting_lock:
            for acting, trained in zip(self.acting_net.parameters(), self.net.parameters()):
                acting.copy_(trained)

    @contextmanager
    def _acting(self):
        with self._acting_lock:
            self.acting_net.eval()
            yield self.acting_net

    @torch.inference_mode()
    def q_maps(self, obs: Observation) -> torch.Tensor:
        """(2, R, H, W) Q maps of one state (channel order PRIMITIVES); grasp_only: the push maps are -inf
        (never computed: valid_masks allows no push, so no decision or max_q reads them)."""
        heads = (GRASP,) if self.config.grasp_only else None
        with self._acting() as net, autocast(self.device, self.compute_dtype):
            return net.q_maps(self._input([obs]), heads).float()

    @torch.inference_mode()
    def q_maps_many(self, observations) -> torch.Tensor:
        """(N, 2, R, H, W) Q maps of N states in one forward pass (on a CPU one state's rotations per pass:
        a batch of several states' activations outgrows the caches, and the measured batch of 4 states
        cost 1.4-1.6x four single passes, where one state per pass costs what they do, bit for bit)."""
        with self._acting() as net, autocast(self.device, self.compute_dtype):
            return net.q_maps_many(self._input(list(observations)), state_per_pass=self.device.type == "cpu").float()

    def _masked(self, q: torch.Tensor, masks: np.ndarray, avoid=()) -> torch.Tensor:
        """q with invalid actions (and the `avoid` squares) set to -inf."""
        allowed = torch.from_numpy(masks).to(q.device)[:, None]  # (2, 1, H, W)
        if avoid:
            allowed = allowed.expand(-1, q.shape[1], -1, -1).clone()
            radius = self.config.avoid_radius_cells
            for p, rot, row, col in avoid:
                rotations = {rot, symmetric_rotation(rot, self.config.num_rotations)} if p == GRASP else {rot}
                r0, r1 = max(0, row - radius), row + radius + 1
                c0, c1 = max(0, col - radius), col + radius + 1
                for r in rotations:
                    allowed[p, r, r0:r1, c0:c1] = False
            if not bool(allowed.any()):  # everything avoided: fall back to the plain masks
                allowed = torch.from_numpy(masks).to(q.device)[:, None]
        return q.masked_fill(~allowed, -math.inf)

    @torch.inference_mode()
    def q_value(self, obs: Observation, primitive: int, rotation: int, row: int, col: int) -> float:
        """Q(obs, a) of one action, computing only its rotation (cheaper than `q_maps`)."""
        with self._acting() as net, autocast(self.device, self.compute_dtype):
            q = net(self._input([obs]), torch.tensor([rotation], device=self.device)).float()
        return float(q[0, primitive, row, col])

    def max_q(self, obs: Observation) -> float:
        """max over valid actions of Q(obs, .)."""
        return float(self._masked(self.q_maps(obs), valid_masks(obs.depth, self.config)).max())

    def decide(self, obs: Observation, explore: bool | None = None, avoid=()) -> Decision:
        """Choose the next action for state `obs` (epsilon-greedy in training, greedy in eval).

        `avoid`: (primitive index, rotation, row, col) of actions that already failed on this unchanged
        scene; the greedy choice skips a square of +-avoid_radius_cells around each, at that rotation (and,
        for a grasp, its symmetric one). Without it a frozen greedy policy repeats a failed grasp forever on a
        scene it did not change. max_q stays the unmasked-by-avoid maximum (it is a value of the state).
        """
        threads = self.thread_chooser.choose() if self.thread_chooser else self.decide_threads
        _use_threads(threads)
        start = time.perf_counter()
        q = self.q_maps(obs)
        if self.thread_chooser:
            self.thread_chooser.record(threads, (time.perf_counter() - start) * 1e3)
        return self._choose(q, obs, explore, avoid, start)

    def decide_many(self, observations, avoids=None) -> list[Decision]:
        """`decide` for several states (e.g. one per cell of a fleet) in one batched forward pass.

        The same decisions as calling `decide` on each in turn (exploration draws in the same order);
        each decision's decision_ms is the whole batch's time.
        """
        observations = list(observations)
        avoids = list(avoids) if avoids is not None else [()] * len(observations)
        if len(avoids) != len(observations):
            raise ValueError(f"{len(observations)} states but {len(avoids)} avoid lists")
        if not observations:
            return []
        _use_threads(self.thread_chooser.best() if self.thread_chooser else self.decide_threads)
        start = time.perf_counter()
        q_all = self.q_maps_many(observations)
        decisions = [self._choose(q, obs, None, avoid, start) for q, obs, avoid in zip(q_all, observations, avoids)]
        batch_ms = (time.perf_counter() - start) * 1e3
        for decision in decisions:
            decision.decision_ms = batch_ms
        return decisions

    def _choose(self, q: torch.Tensor, obs: Observation, explore: bool | None, avoid, start: float) -> Decision:
        """The action from one state's Q maps (see `decide`)."""
        masks = valid_masks(obs.depth, self.config)
        state_masked = self._masked(q, masks)
        max_q = float(state_masked.max())
        masked = self._masked(q, masks, avoid) if avoid else state_masked
        flat = int(torch.argmax(masked))
        _, r, h, w = q.shape
        p, rot, row, col = np.unravel_index(flat, (2, r, h, w))
        epsilon = self.current_epsilon()
        explored = (self.rng.random() < epsilon) if explore is None else bool(explore)
        if explored:
            allowed = [k for k in range(2) if masks[k].any()]
            p = allowed[int(self.rng.integers(len(allowed)))]
            rot = int(self.rng.integers(r))
            cells = np.flatnonzero(masks[p])
            row, col = np.unravel_index(int(cells[self.rng.integers(cells.size)]), (h, w))
        q_value = float(q[p, rot, row, col])
        if not self.eval_mode:
            self.steps += 1
        return Decision(PRIMITIVES[int(p)], int(rot), int(row), int(col), q_value, max_q, bool(explored),
                        float(epsilon), (time.perf_counter() - start) * 1e3, q)

    # -- learning ----------------------------------------------------------------------------------

    def _prepared_inputs(self, observations, keep: bool) -> tuple[torch.Tensor, tuple[int, int, int, int]]:
        """PixelQNetwork.prepare of the observations' network inputs; with `keep`, each observation's is kept
        (PreparedInputs) for when the same object comes back."""
        if not keep:
            return self.net.prepare(self._input(observations))
        made = [self.prepared.get(obs, lambda o: self.net.prepare(self._input([o]))) for obs in observations]
        return torch.cat([padded for padded, _ in made]), made[0][1]

    def _gradient_step(self, states, primitives, rotations, rows, cols, labels,
                       keep: bool = False) -> tuple[float, np.ndarray]:
        """One optimizer step of Huber(Q(s, a), y) on the executed pixels; returns (loss, predictions).
        `keep`: the states are the replay memory's decoded ones, which come back (their inputs are kept)."""
        cfg = self.config
        n = len(states)
        index = list(range(n))
        rot = list(rotations)
        if cfg.grasp_symmetry:  # the same grasp seen half a turn round
            for k in range(n):
                if primitives[k] == GRASP:
                    index.append(k)
                    rot.append(symmetric_rotation(rotations[k], cfg.num_rotations))
        unique: dict[int, int] = {}  # a state drawn twice, or a grasp and its half turn, is prepared once
        for obs in states:
            unique.setdefault(id(obs), len(unique))
        distinct = list({id(obs): obs for obs in states}.values())
        self.net.train()
        pick = lambda values, dtype=torch.long: torch.tensor([values[i] for i in index], dtype=dtype, device=self.device)  # noqa: E731
        with autocast(self.device, self.compute_dtype):  # the trunk sees only each executed cell's window
            prepared = self._prepared_inputs(distinct, keep)
            q = self.net.executed_q(None, torch.tensor(rot, device=self.device), pick(rows), pick(cols),
                                    images=pick([unique[id(obs)] for obs in states]), prepared=prepared,
                                    windowed=cfg.windowed_update).float()
        loss, predicted = executed_pixel_loss(q, pick(primitives), pick([float(v) for v in labels], torch.float32),
                                              cfg.huber_delta)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        return float(loss.detach()), predicted[:n].detach().cpu().numpy()

    def learn(self, t: Transition) -> LearnStats | None:
        """Train on one transition (online step + replay step) and store it. No-op in eval mode."""
        if self.eval_mode:
            return None
        _use_threads(self.learn_threads)
        start = time.perf_counter()
        d = t.decision
        y = self.label_of(t)
        loss, _ = self._gradient_step([t.state], [d.primitive_index], [d.rotation], [d.row], [d.col], [y])
        self.updates += 1
        replay_loss, replayed = self.replay_update()
        self._store(t, y)
        return LearnStats(y, loss, replay_loss, replayed, (time.perf_counter() - start) * 1e3, len(self.memory))

    def label_of(self, t: Transition) -> float:
        return dqn_label(t.reward, t.next_value, self.config.gamma, t.future)

    def remember(self, t: Transition, side: bool = False) -> LearnStats | None:
        """Store a transition without training on it (a learner below one update per attempt; a hindsight-
        relabelled experience, `side=True`: beside the stream, see ReplayMemory.add). No-op in eval."""
        if self.eval_mode:
            return None
        y = self.label_of(t)
        self._store(t, y, side)
        return LearnStats(y, math.nan, math.nan, 0, 0.0, len(self.memory))

    def replay_update(self) -> tuple[float, int]:
        """One optimizer step on a replayed minibatch: (its mean loss or nan, experiences replayed)."""
        cfg = self.config
        if self.eval_mode or len(self.memory) < max(1, cfg.replay_start) or cfg.batch_size <= 0:
            return math.nan, 0
        _use_threads(self.learn_threads)
        indices = self.sampler.sample(self.memory, cfg.batch_size, self.rng)
        if not indices.size:
            return math.nan, 0
        samples = self.memory.get(indices, next_states=cfg.replay_relabel)
        labels = [s.label for s in samples]
        new_next = None
        if cfg.replay_relabel:
            new_next = [self.max_q(s.next_state) if (s.future and s.next_state is not None) else 0.0
                        for s in samples]
            labels = [dqn_label(s.reward, v, cfg.gamma, s.future) for s, v in zip(samples, new_next)]
        replay_loss, predicted = self._gradient_step(
            [s.state for s in samples], [s.primitive for s in samples], [s.rotation for s in samples],
            [s.row for s in samples], [s.col for s in samples], labels, keep=True)
        self.memory.update(indices, predicted=predicted, label=labels if cfg.replay_relabel else None,
                           next_value=new_next)
        self.replay_updates += 1
        return replay_loss, int(indices.size)

    def _store(self, t: Transition, y: float, side: bool = False) -> None:
        d = t.decision
        self.memory.add(t.state, d.primitive_index, d.rotation, d.row, d.col, t.reward, y, next_state=t.next_state,
                        next_value=t.next_value if t.future else 0.0, future=t.future, predicted=d.q_value,
                        scene_reset=t.scene_reset, step=self.steps, side=side)

    # -- checkpoints -------------------------------------------------------------------------------

    def counters(self) -> dict[str, int]:
        return {"steps": self.steps, "updates": self.updates, "replay_updates": self.replay_updates}

    def save(self, directory: str | os.PathLike, extra: dict | None = None) -> Path:
        """Write the checkpoint (agent.pt + its replay file) into `directory`; returns agent.pt's path.

        `extra` (JSON-able) travels along, e.g. the node's attempt and success counters.
        """
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        replay_name = f"replay-{self.memory.total_added:08d}-{self.updates:08d}.npz"
        self.memory.save(directory / replay_name)
        payload = {
            "format": CHECKPOINT_FORMAT,
            "config": self.config.to_dict(),
            "network": self.net.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "counters": self.counters(),
            "rng": json.dumps(self.rng.bit_generator.state),
            "replay": {"file": replay_name, "size": len(self.memory), "total_added": self.memory.total_added},
            "extra": json.dumps(extra or {}),
            "torch_version": str(torch.__version__),
        }
        path = directory / CHECKPOINT_FILE
        atomic_write(path, lambda f: torch.save(payload, f))
        for old in directory.glob("replay-*.npz"):
            if old.name != replay_name:
                old.unlink(missing_ok=True)
        remove_stale_temporaries(directory)  # what a writer killed mid-write (kill -9) left behind
        return path

    def export_model(self, path: str | os.PathLike, description: dict | None = None) -> Path:
        """Write the network alone (see the module docstring) to `path` (a .pt file, or a directory that gets
        policy.pt); `description` (JSON-able) says how it was trained. Returns the file's path."""
        path = Path(path)
        if path.suffix != ".pt":
            path = path / MODEL_FILE
        path.parent.mkdir(parents=True, exist_ok=True)
        weights = {k: v.detach().to("cpu", torch.float32).contiguous() for k, v in self.net.state_dict().items()}
        payload = {"format": MODEL_FORMAT, "config": self.config.to_dict(), "network": weights,
                   "counters": self.counters(), "description": json.dumps(description or {}),
                   "torch_version": str(torch.__version__)}
        atomic_write(path, lambda f: torch.save(payload, f))
        return path

    @staticmethod
    def read_checkpoint(directory: str | os.PathLike) -> dict:
        """The validated payload of a checkpoint (a directory holding agent.pt, or the file itself) or of a model
        (a directory holding policy.pt and no agent.pt, or the file); payload["format"] says which."""
        path = Path(directory)
        if path.is_dir():
            path = path / (MODEL_FILE if (path / MODEL_FILE).is_file() and not (path / CHECKPOINT_FILE).is_file()
                           else CHECKPOINT_FILE)
        payload = load_payload(path, (CHECKPOINT_FORMAT, MODEL_FORMAT), ("config", "network", "counters"),
                               CheckpointError, not_a="grasp_cell checkpoint or model", kind="checkpoint")
        if payload["format"] == CHECKPOINT_FORMAT:
            missing = [k for k in ("optimizer", "rng", "replay", "extra") if k not in payload]
            if missing:
                raise CheckpointError(f"{path}: checkpoint lacks {missing}")
        payload["path"] = str(path)
        return payload

    @staticmethod
    def read_model_description(path: str | os.PathLike) -> dict:
        """What a model says about its training (its `description`); {} for a checkpoint."""
        payload = DQNAgent.read_checkpoint(path)
        if payload["format"] != MODEL_FORMAT:
            return {}
        try:
            return dict(json.loads(payload["description"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"{payload['path']}: unreadable description ({exc})") from None

    @classmethod
    def load(cls, directory: str | os.PathLike, config: AgentConfig | None = None,
             eval_mode: bool = False) -> tuple[DQNAgent, dict]:
        """An agent restored from a checkpoint, and the checkpoint's `extra` dict.

        With `config`, its values win (e.g. another device or replay strategy) but the architecture fields
        must match the checkpoint's; without it the stored config is used, which resumes exactly.
        """
        payload = cls.read_checkpoint(directory)
        try:
            stored = AgentConfig.from_dict(payload["config"])
        except (TypeError, ValueError) as exc:
            raise CheckpointError(f"{payload['path']}: unusable config ({exc})") from None
        if config is None:
            config = stored
        mismatch = [f for f in ARCHITECTURE_FIELDS if getattr(config, f) != getattr(stored, f)]
        if mismatch:
            raise CheckpointError(f"{payload['path']}: network differs in {mismatch} "
                                  f"(checkpoint: {[getattr(stored, f) for f in mismatch]}, "
                                  f"requested: {[getattr(config, f) for f in mismatch]})")
        agent = cls(config, eval_mode=eval_mode)
        extra = agent._restore(payload, Path(payload["path"]).parent)
        return agent, extra

    def _restore(self, payload: dict, directory: Path) -> dict:
        where = payload["path"]
        try:
            self.net.load_state_dict(payload["network"])
        except (RuntimeError, KeyError, TypeError) as exc:
            raise CheckpointError(f"{where}: network weights do not fit ({str(exc).splitlines()[0]})") from None
        if payload["format"] == MODEL_FORMAT:  # the network alone: counters only (epsilon goes on from there)
            try:
                self.steps, self.updates = int(payload["counters"]["steps"]), int(payload["counters"]["updates"])
            except (KeyError, TypeError, ValueError) as exc:
                raise CheckpointError(f"{where}: counters unreadable ({exc})") from None
            self.net.to(memory_format=torch.channels_last)
            self.sync_acting()
            return {}
        same_optimizer = AgentConfig.from_dict(payload["config"]).optimizer == self.config.optimizer
        if same_optimizer:
            try:
                self.optimizer.load_state_dict(payload["optimizer"])
            except (ValueError, KeyError, TypeError) as exc:
                raise CheckpointError(f"{where}: optimizer state does not fit ({exc})") from None
            for group in self.optimizer.param_groups:  # a config override of lr / decay wins
                group["lr"] = self.config.lr
                group["weight_decay"] = self.config.weight_decay
        try:
            counters = payload["counters"]
            self.steps, self.updates = int(counters["steps"]), int(counters["updates"])
            self.replay_updates = int(counters["replay_updates"])
            self.rng.bit_generator.state = json.loads(payload["rng"])
            extra = json.loads(payload["extra"])
            replay = payload["replay"]
            replay_file = str(replay["file"])
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"{where}: counters, RNG or replay entry unreadable ({exc})") from None
        if Path(replay_file).name != replay_file:
            raise CheckpointError(f"{where}: replay file name {replay_file!r} must be a plain name")
        try:
            self.memory = ReplayMemory.load(directory / replay_file, self.config.replay_capacity)
        except ReplayFormatError as exc:
            raise CheckpointError(f"{where}: its replay memory is unusable: {exc}") from None
        if self.memory.total_added != int(replay.get("total_added", -1)):
            raise CheckpointError(f"{where}: replay file holds {self.memory.total_added} experiences added, "
                                  f"checkpoint expects {replay.get('total_added')}")
        self.net.to(memory_format=torch.channels_last)
        self.sync_acting()
        return extra
