"""The learner thread: it turns completed steps (a single cell's, or every cell's of a fleet) into updates,
free of ROS.

Ape-X's split (Horgan et al. 2018, Distributed Prioritized Experience Replay): the cells act with a copy of
the network (`DQNAgent.start_acting_copy`) and never wait on training; this thread learns from their steps
in arrival order and refreshes that copy after each update.

How much it trains is a replay ratio, `updates_per_attempt` (updates per completed step, any
value >= 0): each step adds the ratio to a credit; a whole credit buys one update (the online step on the
step's own pixel and one replayed minibatch, `DQNAgent.learn`), every further whole credit one more replayed
minibatch, and a step that buys none is only stored. When the steps arrive faster than it can train (more
than `max_backlog` waiting), it stores them without training until it has caught up, so it never falls
behind the cells; `stats()` says how often, and the ratio actually reached.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass
from collections.abc import Callable

from .loop import OnlineLoop, Step


@dataclass
class LearnerStats:
    steps: int = 0  # steps taken in (all stored)
    updates: int = 0  # online + replay updates (DQNAgent.learn)
    extra_replay_updates: int = 0  # replay-only updates (ratio > 1)
    stored_only: int = 0  # steps the ratio gave no update
    skipped_for_backlog: int = 0  # steps stored without the update the ratio asked for
    max_backlog_seen: int = 0
    busy_s: float = 0.0  # time spent training

    def achieved_ratio(self) -> float:
        return self.updates / self.steps if self.steps else math.nan


class Learner:
    """Learns from (cell, step) items on its own thread; `on_learnt(cell, step)` runs after each, there too."""

    def __init__(self, loop: OnlineLoop, updates_per_attempt: float, on_learnt: Callable[[str, Step], None],
                 max_backlog: int = 8, log: Callable[[str], None] = print) -> None:
        if updates_per_attempt < 0:
            raise ValueError(f"updates_per_attempt must be >= 0, got {updates_per_attempt}")
        self.loop, self.ratio, self.on_learnt = loop, float(updates_per_attempt), on_learnt
        self.max_backlog, self.log = max(1, int(max_backlog)), log
        self._queue: deque = deque()
        self._wake = threading.Condition()
        self._credit = 0.0
        self._stop = False
        self._tasks: deque = deque()  # callables to run between updates (checkpoints)
        self.counters = LearnerStats()
        self.errors = 0
        self._thread = threading.Thread(target=self._run, name="learner", daemon=True)
        self._thread.start()

    def submit(self, cell: str, step: Step) -> None:
        with self._wake:
            self._queue.append((cell, step))
            self.counters.max_backlog_seen = max(self.counters.max_backlog_seen, len(self._queue))
            self._wake.notify()

    def call_soon(self, task: Callable[[], None]) -> None:
        """Run `task` on the learner thread between two updates (e.g. a checkpoint: no update half done)."""
        with self._wake:
            self._tasks.append(task)
            self._wake.notify()

    def backlog(self) -> int:
        return len(self._queue)

    def stats(self) -> dict:
        c = self.counters
        return {"steps_learnt": c.steps, "updates": c.updates, "extra_replay_updates": c.extra_replay_updates,
                "stored_only": c.stored_only, "skipped_for_backlog": c.skipped_for_backlog,
                "achieved_updates_per_attempt": c.achieved_ratio(), "updates_per_attempt": self.ratio,
                "backlog": self.backlog(), "max_backlog_seen": c.max_backlog_seen, "busy_s": c.busy_s}

    def plan(self, backlog: int) -> int:
        """Updates the next step gets (0 = stored only), given the steps still waiting behind it."""
        self._credit += self.ratio
        wanted = int(math.floor(self._credit + 1e-9))
        self._credit -= wanted
        if wanted and backlog >= self.max_backlog:
            self.counters.skipped_for_backlog += 1
            return 0
        return wanted

    def _run(self) -> None:
        while True:
            with self._wake:
                while not self._queue and not self._tasks and not self._stop:
                    self._wake.wait()
                if self._tasks:
                    task = self._tasks.popleft()
                    item = None
                elif self._queue:
                    task, item = None, self._queue.popleft()
                    backlog = len(self._queue)
                else:
                    return  # stopped and drained
            if task is not None:
                self._guarded(task)
                continue
            cell, step = item
            self._guarded(self._learn, cell, step, self.plan(backlog))

    def _learn(self, cell: str, step: Step, updates: int) -> None:
        start = time.perf_counter()
        agent = self.loop.agent
        self.loop.learn(step, update=updates > 0)
        if step.stats is None:  # eval mode (or a step recorded, not learnt): nothing trained
            updates = 0
        for _ in range(updates - 1):
            agent.replay_update()
        if updates:
            agent.sync_acting()
            self.counters.updates += 1
            self.counters.extra_replay_updates += updates - 1
        else:
            self.counters.stored_only += 1
        self.counters.steps += 1
        self.counters.busy_s += time.perf_counter() - start
        self.on_learnt(cell, step)

    def _guarded(self, work: Callable[..., None], *args) -> None:
        try:
            work(*args)
        except Exception as error:  # one bad step must not end learning for every cell
            self.errors += 1
            self.log(f"learner: {type(error).__name__}: {error}")

    def close(self, timeout: float = 120.0) -> bool:
        """Learn what is queued, then stop the thread; False if it was still learning after `timeout` s."""
        with self._wake:
            self._stop = True
            self._wake.notify()
        self._thread.join(timeout)
        return not self._thread.is_alive()
