"""policy_node's ROS parameters as a table (pure: names, defaults, descriptions, ranges).

Each row is `(name, default, description, low, high, read_only, choices)`, the arguments of
`cell_contract.params.declare`. The workspace bounds come from `cell_contract.params.declare_workspace`.
"""

from __future__ import annotations

from cell_contract.shapes import SHAPES

from .agent import OPTIMIZERS, AgentConfig
from .network import NETWORK_PRESETS
from .precision import PRECISIONS
from .replay import REPLAY_STRATEGIES

_d = AgentConfig()
RUN = True  # read_only
LIVE = False

NODE_PARAMETERS = (
    ("run_dir", "runs/policy", "directory for attempts.csv, metrics.csv and checkpoints/", None, None, RUN, None),
    ("resume", False, "continue from run_dir/checkpoints if it holds a checkpoint", None, None, RUN, None),
    ("init_checkpoint", "", "checkpoint or model (a directory or the .pt file) to start from, e.g. models/default, "
     "the shipped network ('default' names it too)", None, None, RUN, None),
    ("eval", False, "greedy actions, no learning, no checkpoints (measure a frozen policy)", None, None, LIVE, None),
    ("target_shape", "", "targeted mode: +1 when this shape is lifted, -1 for another ('' = untargeted; "
     "the outcome's target_shape wins when set)", None, None, LIVE, ("",) + SHAPES),
    ("identifier", "", "shape identifier file (grasp_cell identify): given at start, the network takes a "
     "5th input channel, the target's mask from it ('' = none: 4 channels)", None, None, LIVE, None),
    ("hindsight", True, "targeted mode with an identifier: a lift of another shape is also stored as a success "
     "for that shape (its mask remade; no sim cost)", None, None, RUN, None),
    ("max_attempts", 0, "stop acting after this many grasp attempts (0 = never)", 0, 10**9, LIVE, None),
    ("checkpoint_every", 50, "grasp attempts between checkpoints (0 = only at shutdown)", 0, 10**6, LIVE, None),
    ("metrics_block", 50, "grasp attempts per metrics.csv row", 1, 10**6, RUN, None),
    ("algo_name", "", "metrics.csv `algo` column ('' = DQN-<replay>)", None, None, RUN, None),
    ("command_listeners", 1, "send a command only once this many subscribers listen to it: the sim, "
     "plus e.g. a bag recorder that must see every command", 1, 64, LIVE, None),
    ("q_map_listeners", 0, "make the first decision only once this many subscribers listen to /policy/q_maps (a "
     "viewer that records every decision's Q maps; 0 = no wait)", 0, 64, LIVE, None),
    ("q_map_listeners_timeout", 30.0, "wall seconds the first decision waits for q_map_listeners before it is "
     "made without them (logged)", 0.5, 3600.0, LIVE, None),
    ("outcome_timeout", 30.0, "wall seconds to wait for a command's outcome before re-synchronising", 0.5, 3600.0, LIVE, None),
    ("state_timeout", 10.0, "wall seconds to wait for s' after an outcome", 0.5, 3600.0, LIVE, None),
    ("request_frame_after", 5.0, "wall seconds without a usable heightmap before asking the sim for a "
     "new scene on /grasp_cell/reset_scene (0 = never)", 0.0, 3600.0, LIVE, None),
    ("drive_cell", True, "decide and publish the cell's commands itself; false: only answer "
     "/policy/get_action_candidates and learn from the outcomes reported for the candidates it served (an external "
     "executor drives the cell)", None, None, RUN, None),
    ("service_queue_depth", 16, "requests to /policy/get_action_candidates that wait their turn", 1, 1024, RUN, None),
)
CELLS_DESCRIPTION = ("a fleet: the cells this learner serves, a count (2 = /cell_0, /cell_1) or their namespaces "
                     "('cell_a,cell_b' or a string array); '' = the one cell of the node's own namespace")
# the learner thread's (a fleet's and a single cell's alike: policy_node.learner)
LEARNER_PARAMETERS = (
    ("updates_per_attempt", 1.0, "the learner thread's replay ratio, updates per completed step (< 1: some steps "
     "are only stored; > 1: extra replayed minibatches)", 0.0, 16.0, LIVE, None),
    ("learner_backlog", 8, "steps waiting for the learner thread beyond which it stores them without training, "
     "so it never falls behind the cell(s)", 1, 10**6, RUN, None),
)
GRID_NOTE = "until /heightmap/metadata arrives"
RESOLUTION = ("resolution", 0.002, f"heightmap cell size (m) {GRID_NOTE}", 0.0005, 0.1, RUN, None)

# agent hyper-parameters: AgentConfig fields of the same name
AGENT_PARAMETERS = (
    ("replay", _d.replay, "replay strategy", None, None, RUN, REPLAY_STRATEGIES),
    ("tail_length", _d.tail_length, "replay tail: the most recent experiences", 1, 10**6, RUN, None),
    ("tail_fraction", _d.tail_fraction, "tail_prioritized: share of draws from the tail", 0.0, 1.0, RUN, None),
    ("batch_size", _d.batch_size, "experiences replayed per update", 0, 256, RUN, None),
    ("priority_exponent", _d.priority_exponent, "prioritized: power law over surprise rank", 1.0, 10.0, RUN, None),
    ("replay_capacity", _d.replay_capacity, "experiences kept (oldest evicted)", 1, 10**7, RUN, None),
    ("replay_relabel", _d.replay_relabel, "recompute max Q(s') of replayed experiences", None, None, RUN, None),
    ("lr", _d.lr, "learning rate", 1e-7, 1.0, LIVE, None),
    ("optimizer", _d.optimizer, "optimizer", None, None, RUN, OPTIMIZERS),
    ("weight_decay", _d.weight_decay, "L2 weight decay", 0.0, 1.0, RUN, None),
    ("gamma", _d.gamma, "future discount", 0.0, 0.99, RUN, None),
    ("epsilon_start", _d.epsilon_start, "exploration at step 0", 0.0, 1.0, LIVE, None),
    ("epsilon_end", _d.epsilon_end, "exploration floor", 0.0, 1.0, LIVE, None),
    ("epsilon_decay_steps", _d.epsilon_decay_steps, "e-folding steps of epsilon (0 = always epsilon_end)", 0.0, 1e7, LIVE, None),
    ("grasp_only", _d.grasp_only, "never push", None, None, RUN, None),
    ("grasp_symmetry", _d.grasp_symmetry, "also train each grasp at yaw + pi", None, None, RUN, None),
    ("mask_empty_cells", _d.mask_empty_cells, "grasp only on object cells, push only near objects", None, None, RUN, None),
    ("min_object_height", _d.min_object_height, "height (m) above which a cell is an object", 0.0, 0.2, RUN, None),
    ("push_reach_cells", _d.push_reach_cells, "pushes start within this many cells of an object", 0, 200, RUN, None),
    ("avoid_radius_cells", _d.avoid_radius_cells, "half-size of the square skipped around such an action", 0, 100, RUN, None),
    ("network", _d.network, "Q network: narrow (the trunk once per rotation at half the channels; CPU default), small "
     "(full width), shared (the trunk once per state), separable, or large (GPU)", None, None, RUN, NETWORK_PRESETS),
    ("precision", _d.precision, "auto = bf16 convolutions on CPUs with native bf16", None, None, RUN, PRECISIONS),
    ("device", _d.device, "auto (CUDA when available), cpu, cuda, cuda:N", None, None, RUN, None),
    ("threads", _d.threads, "torch threads for decisions (0 = the faster of every core and one, re-timed as it runs)", 0, 256, RUN, None),
    ("learn_threads", _d.learn_threads, "torch threads for updates, which overlap the sim's next "
     "primitive (0 = every core but one)", 0, 256, RUN, None),
    ("windowed_update", _d.windowed_update, "updates run the trunk on each executed cell's window (false: on "
     "the whole maps, the same values and gradients, slower; for checking that learning is unchanged)",
     None, None, RUN, None),
    ("seed", _d.seed, "seed of the network init, exploration and replay sampling", 0, 2**31 - 1, RUN, None),
)
AVOID_REPEATS = ("avoid_repeats", True, "do not repeat an action that failed on a scene that has not changed since",
                 None, None, RUN, None)
AGENT_KEYS = tuple(row[0] for row in AGENT_PARAMETERS)
# enforced by the node's on-set callback (rclpy checks ranges itself, not choices)
CHOICES = {row[0]: row[6] for row in NODE_PARAMETERS + AGENT_PARAMETERS if row[6]}
EPSILON_KEYS = ("epsilon_start", "epsilon_end", "epsilon_decay_steps")


def agent_config(values: dict) -> AgentConfig:
    """The AgentConfig the parameter values describe; the mask channel follows whether an identifier is
    configured (architecture), not whether its file loads."""
    return AgentConfig(**{k: values[k] for k in AGENT_KEYS}, use_target_mask=bool(values["identifier"]))
