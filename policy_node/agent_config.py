"""AgentConfig: every hyper-parameter of the DQN agent, the one typed configuration its three parts read
(acting.py, learning.py, checkpoint.py; agent.py composes them and re-exports this class)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from .actions import NUM_ROTATIONS
from .network import NetworkConfig
from .payloads import config_from_dict
from .precision import PRECISIONS
from .replay import REPLAY_STRATEGIES
from .state import input_channels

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
