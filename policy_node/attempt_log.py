"""The run directory's tables: attempts.csv (one row per action) and metrics.csv (success per block), and
the values of /policy/metrics.

Pure Python; the node writes through these so a test can read the same files back.

- attempts.csv: one row per action the policy learned from (grasps and pushes; `primitive` tells),
  appended as it happens, each row in one write that is undone if it fails (a full disk leaves no torn row).
  On resume it is cut back to the checkpoint's last action, so a crash between checkpoints does not leave rows
  the resumed run will write again.
- A fleet (one learner, several cells: `FleetRecord`) writes the same files with a `cell` column first;
  `action` and `attempt` then count the whole fleet's, in the order the learner learnt them.
- metrics.csv: the targeted-shape paper's format `algo,ts,#episodes,success`: one row per block of
  `block` grasp attempts, ts = grasp attempts so far, success = the block's success ratio (targeted
  mode: target hits / attempts). Rewritten whole (temporary file + rename) when a block completes.
"""

from __future__ import annotations

import csv
import functools
import io
import math
import os
import time
from collections import deque
from pathlib import Path

from cell_contract.files import atomic_write_text
from cell_contract.run_tables import ATTEMPTS_CSV, METRICS_CSV, read_table

ATTEMPT_FIELDS = (
    "action", "attempt", "primitive", "executed", "x", "y", "z", "yaw", "rotation", "row", "col", "explored",
    "q_value", "success", "reward", "label", "target_shape", "target_hit", "changed", "scene_reset", "epsilon",
    "loss", "replay_loss", "replay_size", "replay", "decision_ms", "update_ms", "stamp_ns", "outcome_stamp_ns",
    "next_stamp_ns", "wall_time",
)
FLEET_ATTEMPT_FIELDS = ("cell",) + ATTEMPT_FIELDS
METRICS_FIELDS = ("algo", "ts", "#episodes", "success")


def _truthy(text: str) -> bool:
    return str(text).strip().lower() in ("1", "true", "1.0")


class AttemptLog:
    """attempts.csv, append-only with resume truncation."""

    def __init__(self, path: str | os.PathLike, keep_actions: int | None = None, fields=ATTEMPT_FIELDS) -> None:
        """Open `path` for appending; with `keep_actions`, first drop rows whose action is beyond it
        (None: start a new file, replacing any old one)."""
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        kept: list[dict] = []
        if keep_actions is not None and self.path.exists():
            for row in read_table(self.path):
                try:
                    if int(row["action"]) <= keep_actions:
                        kept.append(row)
                except (KeyError, TypeError, ValueError):
                    continue  # a torn last line from a crash
        self.rows_kept = kept
        self.fields = fields
        atomic_write_text(self.path, _csv_text(fields, kept))
        # unbuffered: a row that fails half-way (ENOSPC) is cut off again, and no buffer holds its rest for later
        self._handle = open(self.path, "ab", buffering=0)

    def write(self, row: dict) -> None:
        """Append one row whole; on an OSError (a full disk) the file is cut back to its last complete row and the
        error raised."""
        buffer = io.StringIO()
        csv.DictWriter(buffer, fieldnames=self.fields, extrasaction="ignore").writerow(
            {k: _cell(v) for k, v in row.items()})
        data = buffer.getvalue().encode()
        end = os.fstat(self._handle.fileno()).st_size
        try:
            written = 0
            while written < len(data):
                written += os.write(self._handle.fileno(), data[written:])
        except OSError:
            os.ftruncate(self._handle.fileno(), end)
            raise

    def close(self) -> None:
        if not self._handle.closed:
            self._handle.close()


def _cell(value):
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, float):
        return f"{value:.6g}"
    return value


class SuccessTracker:
    """Grasp outcomes in order (1 = success; targeted mode: the target was lifted) and their windows."""

    def __init__(self, outcomes=()) -> None:
        self.outcomes: list[int] = [int(bool(v)) for v in outcomes]
        self._windows = {50: deque(maxlen=50), 200: deque(maxlen=200)}
        for value in self.outcomes:
            for window in self._windows.values():
                window.append(value)

    @classmethod
    def from_rows(cls, rows, targeted_key: str = "target_hit") -> SuccessTracker:
        """Rebuild from attempts.csv rows: executed grasps; a targeted row counts its target_hit."""
        outcomes = []
        for row in rows:
            if row.get("primitive") != "grasp" or not _truthy(row.get("executed", "1")):
                continue
            targeted = bool(row.get("target_shape"))
            outcomes.append(_truthy(row[targeted_key]) if targeted else _truthy(row["success"]))
        return cls(outcomes)

    def add(self, success: bool) -> None:
        value = int(bool(success))
        self.outcomes.append(value)
        for window in self._windows.values():
            window.append(value)

    def __len__(self) -> int:
        return len(self.outcomes)

    def rate(self, window: int | None = None) -> float:
        """Success ratio over the last `window` attempts (all when None); nan before the first."""
        if window in self._windows:
            values = self._windows[window]
        else:
            values = self.outcomes if window is None else self.outcomes[-window:]
        return sum(values) / len(values) if values else float("nan")


def metrics_rows(algo: str, outcomes, block: int) -> list[dict]:
    """One row per complete block of `block` grasp attempts."""
    rows = []
    for end in range(block, len(outcomes) + 1, block):
        chunk = outcomes[end - block:end]
        rows.append({"algo": algo, "ts": end, "#episodes": block, "success": round(sum(chunk) / block, 4)})
    return rows


def write_metrics_csv(path: str | os.PathLike, algo: str, outcomes, block: int) -> None:
    atomic_write_text(path, _csv_text(METRICS_FIELDS, metrics_rows(algo, list(outcomes), block)))


def stops_at_a_failed_write(method):
    """A record's writing method: the first OSError (a full disk) is kept in `failure` and logged, and from then on
    every such method writes nothing, so attempts.csv, metrics.csv and the last good checkpoint stay a consistent
    set to resume from (a later row or checkpoint would have a gap before it)."""
    @functools.wraps(method)
    def guarded(self, *args, **kwargs):
        if self.failure is not None:
            return None
        try:
            return method(self, *args, **kwargs)
        except OSError as error:
            self.failure = error
            self.log(f"cannot write the run directory ({error}): it takes no more writes; the last checkpoint "
                     "stands")
            return None
    return guarded


class RunRecord:
    """A policy run directory: attempts.csv, metrics.csv and checkpoints/ of one cell's loop."""

    failure: OSError | None = None  # the write that failed (stops_at_a_failed_write)

    def __init__(self, run_dir: Path, agent, cell, metrics_block: int, algo_name: str, resumed: bool, log) -> None:
        self.run_dir, self.agent, self.cell = Path(run_dir), agent, cell
        self.checkpoint_dir = self.run_dir / "checkpoints"
        self.metrics_block, self.algo_name, self.log = metrics_block, algo_name, log
        self.attempts = AttemptLog(self.run_dir / ATTEMPTS_CSV, keep_actions=cell.actions if resumed else None)
        self.successes = SuccessTracker.from_rows(self.attempts.rows_kept)
        # what the checkpoint counts: the recorded steps' counters, not the cell's, which the acting thread moves on
        # before its steps reach a learner thread (the replay memory holds what was recorded, no more)
        self.recorded_counts, self.recorded_actions = dict(cell.counts), cell.actions
        self._saved_at = (self.recorded_actions, agent.steps) if resumed else None

    def algo(self) -> str:
        return self.algo_name or f"DQN-{self.agent.config.replay}" + ("-eval" if self.agent.eval_mode else "")

    @stops_at_a_failed_write
    def record(self, step, wall_time: str) -> None:
        if step.counts_as_attempt:
            self.successes.add(step.succeeded)
        self.attempts.write(attempt_row(step, self.agent, wall_time))
        self.recorded_counts.update(step.counts or self.cell.counts)
        self.recorded_actions = step.action

    @stops_at_a_failed_write
    def after_attempt(self, step, checkpoint_every: int) -> None:
        """metrics.csv at every complete block, checkpoints every `checkpoint_every` attempts and at the end."""
        if not step.counts_as_attempt:
            return
        if len(self.successes) % self.metrics_block == 0:
            self.write_metrics()
        if checkpoint_every > 0 and step.attempt % checkpoint_every == 0:
            self.save_checkpoint()
        if 0 < self.cell.max_attempts <= step.attempt:
            self.log(f"max_attempts {self.cell.max_attempts} reached: stopping")
            self.save_checkpoint()

    @stops_at_a_failed_write
    def write_metrics(self) -> None:
        write_metrics_csv(self.run_dir / METRICS_CSV, self.algo(), self.successes.outcomes, self.metrics_block)

    @stops_at_a_failed_write
    def save_checkpoint(self) -> None:
        """Checkpoint (skipped in eval mode and when nothing changed since the last)."""
        if self.agent.eval_mode or self._saved_at == (self.recorded_actions, self.agent.steps):
            return
        start = time.perf_counter()
        self.agent.save(self.checkpoint_dir, extra=dict(self.recorded_counts, actions=self.recorded_actions))
        self._saved_at = (self.recorded_actions, self.agent.steps)
        self.log(f"checkpoint at attempt {self.recorded_counts['attempts']} ({len(self.agent.memory)} experiences, "
                 f"{(time.perf_counter() - start) * 1e3:.0f} ms)")

    def close(self) -> None:
        """The last tables and checkpoint."""
        try:
            if self.successes.outcomes:
                self.write_metrics()
            # counters no step carries (a time-out, a scene reset asked for) are the cell's own to the end
            self.recorded_counts.update({k: self.cell.counts[k] for k in ("timeouts", "resets_requested")
                                         if k in self.cell.counts})
            if self.recorded_actions:
                self.save_checkpoint()
        finally:
            self.attempts.close()


class FleetRecord:
    """A fleet's run directory: attempts.csv with a `cell` column, metrics.csv and checkpoints/ over every
    cell, written by the learner thread as it learns each step (so the files and the checkpoint's replay
    memory always agree). The checkpoint's extra holds each cell's counters (`cells`) and the fleet's."""

    failure: OSError | None = None  # the write that failed (stops_at_a_failed_write)

    def __init__(self, run_dir: Path, agent, metrics_block: int, algo_name: str, resumed_extra: dict | None,
                 log) -> None:
        self.run_dir, self.agent = Path(run_dir), agent
        self.checkpoint_dir = self.run_dir / "checkpoints"
        self.metrics_block, self.algo_name, self.log = metrics_block, algo_name, log
        extra = resumed_extra or {}
        self.actions = int(extra.get("actions", 0))
        self.attempts_total = int(extra.get("attempts", 0))
        self.cells: dict[str, dict] = {k: dict(v) for k, v in dict(extra.get("cells", {})).items()}
        self.attempts = AttemptLog(self.run_dir / ATTEMPTS_CSV, keep_actions=self.actions if resumed_extra else None,
                                   fields=FLEET_ATTEMPT_FIELDS)
        self.successes = SuccessTracker.from_rows(self.attempts.rows_kept)
        self._saved_at = (self.actions, agent.steps) if resumed_extra else None

    def cell_counts(self, cell: str) -> dict:
        """A cell's counters as the record holds them: what a resumed cell starts from (empty for a new one)."""
        return dict(self.cells.get(cell, {}))

    def algo(self) -> str:
        return self.algo_name or f"DQN-{self.agent.config.replay}-fleet" + ("-eval" if self.agent.eval_mode else "")

    @stops_at_a_failed_write
    def record(self, cell: str, step, counts: dict, wall_time: str) -> None:
        """One learnt step of `cell`; `counts` are that cell's counters (CellLoop.counts) at the time."""
        self.actions += 1
        if step.counts_as_attempt:
            self.attempts_total += 1
            self.successes.add(step.succeeded)
        row = attempt_row(step, self.agent, wall_time)
        row.update(cell=cell, action=self.actions, attempt=self.attempts_total)
        self.attempts.write(row)
        mine = self.cells.setdefault(cell, {})
        mine.update({k: v for k, v in counts.items()})
        mine["actions"] = mine.get("actions", 0) + 1
        mine["attempts_learnt"] = mine.get("attempts_learnt", 0) + int(step.counts_as_attempt)

    @stops_at_a_failed_write
    def after_attempt(self, step, checkpoint_every: int) -> None:
        if not step.counts_as_attempt:
            return
        if len(self.successes) % self.metrics_block == 0:
            self.write_metrics()
        if checkpoint_every > 0 and self.attempts_total % checkpoint_every == 0:
            self.save_checkpoint()

    @stops_at_a_failed_write
    def write_metrics(self) -> None:
        write_metrics_csv(self.run_dir / METRICS_CSV, self.algo(), self.successes.outcomes, self.metrics_block)

    @stops_at_a_failed_write
    def save_checkpoint(self) -> None:
        if self.agent.eval_mode or self._saved_at == (self.actions, self.agent.steps):
            return
        start = time.perf_counter()
        self.agent.save(self.checkpoint_dir, extra={"actions": self.actions, "attempts": self.attempts_total,
                                                    "cells": self.cells})
        self._saved_at = (self.actions, self.agent.steps)
        self.log(f"checkpoint at fleet attempt {self.attempts_total} ({len(self.agent.memory)} experiences, "
                 f"{(time.perf_counter() - start) * 1e3:.0f} ms)")

    def close(self) -> None:
        try:
            if self.successes.outcomes:
                self.write_metrics()
            if self.actions:
                self.save_checkpoint()
        finally:
            self.attempts.close()


def attempt_row(step, agent, wall_time: str) -> dict:
    """attempts.csv row of a completed `policy_node.loop.Step` (after its update)."""
    d, stats, outcome = step.pending.decision, step.stats, step.outcome
    x, y, z, yaw = step.pending.pose
    return {
        "action": step.action, "attempt": step.attempt, "primitive": d.primitive,
        "executed": outcome.executed, "x": x, "y": y, "z": z, "yaw": yaw, "rotation": d.rotation,
        "row": d.row, "col": d.col, "explored": d.explored, "q_value": d.q_value, "success": outcome.success,
        "reward": step.result.reward, "label": stats.label if stats else "", "target_shape": step.target,
        "target_hit": step.target_hit, "changed": step.result.changed, "scene_reset": outcome.scene_reset,
        "epsilon": d.epsilon, "loss": stats.loss if stats else "", "replay_loss": stats.replay_loss if stats else "",
        "replay_size": len(agent.memory), "replay": agent.config.replay, "decision_ms": d.decision_ms,
        "update_ms": stats.update_ms if stats else "", "stamp_ns": step.pending.state.stamp_ns,
        # the sim times of s, of the outcome and of s' (empty: learnt without it): one episode's, in this order
        "outcome_stamp_ns": outcome.stamp_ns,
        "next_stamp_ns": step.next_state.stamp_ns if step.next_state is not None else "", "wall_time": wall_time,
    }


def metrics_values(cell, agent, successes: SuccessTracker, decision, stats, loss: float, target: str,
                   mask_cells: int) -> dict:
    """/policy/metrics key-values after an action: `stats` and `loss` are the last update's."""
    counts = cell.counts
    return {
        "attempt": counts["attempts"], "actions": cell.actions, "pushes": counts["pushes"],
        "success_rate_50": successes.rate(50), "success_rate_200": successes.rate(200),
        "success_rate_all": successes.rate(), "epsilon": agent.current_epsilon(),
        "loss": loss, "replay_loss": stats.replay_loss if stats else math.nan,
        "replay_size": len(agent.memory), "replay": agent.config.replay,
        "decision_ms": decision.decision_ms, "update_ms": stats.update_ms if stats else math.nan,
        "mode": "eval" if agent.eval_mode else "train", "steps": agent.steps,
        "rejected": counts["rejected"], "timeouts": counts["timeouts"],
        "lost_states": counts["lost_states"], "target_shape": target,
        "target_mask_cells": mask_cells,
    }


def _csv_text(fields, rows) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=fields, extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    return buffer.getvalue()
