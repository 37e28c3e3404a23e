"""Learning: the agent's updates on the executed pixel, online and replayed, and what it stores.

`learn(t)` labels the transition (y = r + gamma max Q(s'), or r alone), takes one optimizer step of
Huber(Q(s, a), y) on the executed pixel (for a grasp also at the rotation + pi, as VPG does), one on a
minibatch the replay strategy draws, and adds the experience to the replay memory.
"""

from __future__ import annotations

import math
import time
import weakref
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from .acting import Decision, _use_threads
from .actions import GRASP, symmetric_rotation
from .precision import autocast
from .replay import DECODE_CACHE_STATES
from .rewards import label as dqn_label
from .state import Observation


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


def executed_pixel_loss(q: torch.Tensor, primitives: torch.Tensor, labels: torch.Tensor,
                        huber_delta: float = 1.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean Huber loss between Q of each sample's executed primitive and its label.

    q is (N, primitives): Q at each sample's executed cell and rotation (PixelQNetwork.executed_q); every
    other pixel gets no gradient (VPG trains only the executed pixel), nor does the other primitive.
    Returns (loss, the N predictions).
    """
    predicted = q[torch.arange(q.shape[0], device=q.device), primitives]
    return F.smooth_l1_loss(predicted, labels.to(predicted.dtype), beta=huber_delta), predicted


class LearningMixin:
    """DQNAgent's updates. The agent supplies config, eval_mode, device, compute_dtype, net, optimizer,
    learn_threads, rng, sampler, memory, prepared, steps, updates and replay_updates (DQNAgent.__init__), and
    `_input` and `max_q` (ActingMixin)."""

    def _make_optimizer(self) -> torch.optim.Optimizer:
        cfg = self.config
        if cfg.optimizer == "sgd":
            return torch.optim.SGD(self.net.parameters(), lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay)
        return torch.optim.Adam(self.net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)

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
