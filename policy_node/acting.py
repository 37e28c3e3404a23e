"""Acting: the agent's decisions, one state or a batch, and the torch threads they run on.

`decide(s)` computes the Q maps of both primitives at every rotation of s in one forward pass and takes
the arg-max over the valid cells (`valid_masks`), or with probability epsilon(step) a random valid action.
A fleet decides for all its cells at once (`decide_many`) on an acting copy of the network
(`start_acting_copy`) that the learner thread refreshes between updates (`sync_acting`).
"""

from __future__ import annotations

import copy
import math
import os
import statistics
import threading
import time
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import cv2
import numpy as np
import torch

from cell_contract.names import PRIMITIVES

from .actions import GRASP, PUSH, symmetric_rotation
from .precision import autocast
from .state import Observation, batch_inputs

if TYPE_CHECKING:
    from .agent_config import AgentConfig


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
    """The decision's torch thread count when it is automatic: the faster of every core and one, by the median
    of each count's last `window` decisions, the slower one re-timed every `probe_every` decisions.

    Why: the decision runs while the sim waits for it, so unloaded it gets every core (35 vs ~60 ms); but on
    a machine that other work oversubscribes, an OpenMP team whose second thread is descheduled stalls at
    every barrier (measured beside other cells: 2.2 s on 2 threads, 0.7 s on 1). The Q maps are the same
    bit for bit on either count (test_policy_agent), so the choice changes nothing but the time.
    A median, not a running mean: in a cell the other processes' work sometimes lands on a decision's cores,
    and one such decision (40-100 ms on 2 threads against 20) moved a mean past the 1-thread time, and the cell
    then decided on 1 thread until enough probes, 25 decisions apart, brought it back (in the cell, 26-33 ms a
    decision against 20-22 with 2 threads fixed). Load that lasts still turns the median within a window, and a
    probe faster than the current choice's median wins at once (its count's older, loaded times are dropped).
    Each count's first decision is not counted: it builds the thread team and kernels (40 ms on 2 threads against
    17 after), and a cell that met it first decided on 1 thread until the first probe.
    """

    def __init__(self, cores: int, probe_every: int = 25, window: int = 5) -> None:
        self.options = (cores, 1) if cores > 1 else (1,)
        self.probe_every = probe_every
        self.recent: dict[int, deque[float]] = {count: deque(maxlen=window) for count in self.options}
        self.warmed: set[int] = set()  # counts whose first decision, with its one-time set-up, is behind them
        self.decisions = 0

    def median_ms(self) -> dict[int, float]:
        """Each timed count's median over its recent decisions."""
        return {count: statistics.median(times) for count, times in self.recent.items() if times}

    def choose(self) -> int:
        self.decisions += 1
        untried = [count for count in self.options if not self.recent[count]]
        if untried:
            return untried[0]
        best = self.best()
        if len(self.options) > 1 and self.decisions % self.probe_every == 0:
            return next(count for count in self.options if count != best)
        return best

    def best(self) -> int:
        """The faster count so far (every core until both are timed), without counting a decision."""
        return self._faster(self.median_ms())

    def _faster(self, medians: dict[int, float]) -> int:
        if len(medians) < len(self.options):
            return self.options[0]
        return min(self.options, key=medians.__getitem__)

    def record(self, threads: int, ms: float) -> None:
        if threads not in self.warmed:  # a count's first decision builds its thread team and kernels: not its speed
            self.warmed.add(threads)
            return
        medians = self.median_ms()
        best = self._faster(medians)
        if threads != best and best in medians and ms < medians[best]:
            self.recent[threads].clear()  # a probe faster than the current choice: the load it was timed under is gone
        self.recent[threads].append(ms)


def _use_threads(count: int) -> None:
    if torch.get_num_threads() != count:
        torch.set_num_threads(count)  # ~0.1 ms


def first_argmax(values: torch.Tensor) -> int:
    """torch.argmax(values): the flat index of the first maximal element, found row by row (each row's
    maximum, then the first row that holds the largest): the same index, where one flat argmax over a
    decision's 1.6 M cells took 1.8-3 ms and this takes 0.2 ms on the 2-core AMD EPYC."""
    rows = values.reshape(-1, values.shape[-1])
    row_max = rows.amax(1)
    best = row_max.max()
    if torch.isnan(best):  # argmax's order for NaN, which no row maximum can find by equality
        return int(torch.argmax(values))
    row = int(torch.argmax((row_max == best).to(torch.uint8)))
    return row * rows.shape[1] + int(torch.argmax(rows[row]))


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


class ActingMixin:
    """DQNAgent's decisions. The agent supplies config, eval_mode, device, compute_dtype, net, acting_net,
    _acting_lock, thread_chooser, decide_threads, epsilon, rng and steps (DQNAgent.__init__)."""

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
        flat = first_argmax(masked)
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
