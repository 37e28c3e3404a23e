"""A fleet's shared side of the policy node: one learner thread, one run record, batched decisions.

Every cell keeps its own `CellLoop` (cell_port.py); what they share is here. Decisions of the cells waiting
at the same time are made in one `decide_many` call, run by a guard condition once the callbacks already
due have noted their states. Steps go to the learner thread (policy_node.learner) at `updates_per_attempt`,
so no cell waits on training, and come back through `on_learnt` to be recorded and checkpointed.
"""

from __future__ import annotations

import time

from .attempt_log import FleetRecord
from .cell_port import CellPort
from .learner import Learner
from .loop import COUNTERS, WAIT_DECISION, WAIT_NEXT_STATE, OnlineLoop, Step


class FleetSide:
    def __init__(self, node, ports: list[CellPort], loop: OnlineLoop, resumed_extra: dict, *, run_dir,
                 metrics_block: int, algo_name: str, updates_per_attempt: float, learner_backlog: int,
                 dispatch, publish_metrics, checkpoint_every, log) -> None:
        """`dispatch(port, pending)` sends a command; `publish_metrics(port, step)` tells a learnt step;
        `checkpoint_every()` reads the live parameter."""
        self.ports, self.loop, self.log = ports, loop, log
        self._dispatch, self._publish_metrics, self._checkpoint_every = dispatch, publish_metrics, checkpoint_every
        loop.agent.start_acting_copy()  # cells act with a copy the learner refreshes after each update
        self.record = FleetRecord(run_dir, loop.agent, metrics_block, algo_name, resumed_extra=resumed_extra or None,
                                  log=log)
        for port in ports:
            resumed = self.record.cell_counts(port.label)
            port.cell.counts.update({k: int(resumed.get(k, 0)) for k in COUNTERS})
            port.cell.actions = int(resumed.get("actions", 0))
        self._by_label = {port.label: port for port in ports}
        self.learner = Learner(loop, updates_per_attempt, self.on_learnt, max_backlog=learner_backlog, log=log)
        self._decide_guard = node.create_guard_condition(self.decide_waiting)

    def submit(self, port: CellPort, step: Step) -> None:
        self.learner.submit(port.label, step)

    def after_loop(self, port: CellPort) -> None:
        """Learn the steps whose deferred decision was dropped; batch the decisions now due."""
        while port.cell.stranded:
            self.submit(port, port.cell.stranded.pop(0))
        if port.cell.phase == WAIT_DECISION:
            self.decide_soon()

    def decide_soon(self) -> None:
        self._decide_guard.trigger()

    def decide_waiting(self) -> None:
        """One batched decision for every cell waiting on one, then each cell's command."""
        ports = [port for port in self.ports if self.loop.waiting([port.cell])]
        if not ports:
            return
        decisions = self.loop.agent.decide_many([p.cell.wanted for p in ports], [p.cell.avoid for p in ports])
        for port, decision in zip(ports, decisions):
            pending, step = self.loop.decided(port.cell, decision)
            try:
                if pending is not None:
                    self._dispatch(port, pending)
            finally:  # a stop makes the dispatch raise; the step it followed is counted and must still be learnt
                if step is not None:
                    self.submit(port, step)

    def on_learnt(self, label: str, step: Step) -> None:
        """On the learner thread: the step's row, the cell's metrics, checkpoints."""
        port = self._by_label[label]
        port.note_learnt(step)
        self.record.record(label, step, port.cell.counts, f"{time.time():.3f}")
        self._publish_metrics(port, step)
        self.record.after_attempt(step, self._checkpoint_every())
        if step.counts_as_attempt and self._every_cell_learnt_its_attempts():
            # the run is over, as a single cell's is at max_attempts (a limit raised at runtime: again at the new one)
            self.log("every cell reached max_attempts: checkpoint")
            self.record.save_checkpoint()

    def _every_cell_learnt_its_attempts(self) -> bool:
        """Each cell's max_attempts grasps are learnt. Counted from the learner's own records: a cell's counters
        move on the executor thread before its last step reaches the learner."""
        return all(0 < p.cell.max_attempts <= self.record.cell_counts(p.label).get("attempts_learnt", 0)
                   for p in self.ports)

    def metrics(self, port: CellPort) -> dict:
        """The fleet's own values in a cell's metrics."""
        return dict(cell=port.label, fleet_attempts=self.record.attempts_total,
                    **{f"learner_{k}": v for k, v in self.learner.stats().items()})

    def close(self, target: str) -> dict:
        """On the way out: every step still held is learnt (without its s' where it never came), the learner
        drains its queue, the record is closed; returns the learner's figures."""
        for port in self.ports:
            if port.cell.phase == WAIT_NEXT_STATE:  # executed, s' not in yet (its cell stopped first)
                self.submit(port, self.loop.state_lost(port.cell, target))
            port.cell.forget_command()  # steps still waiting on their s' decision: learnt without it
            while port.cell.stranded:
                self.submit(port, port.cell.stranded.pop(0))
        if self.learner.close():  # learns what is queued first
            self.record.close()
        else:  # a checkpoint taken under a running update could hold half of it: the last periodic one stands
            self.log("learner: still learning after its drain timeout: no final checkpoint or metrics.csv block")
        return self.learner.stats()
