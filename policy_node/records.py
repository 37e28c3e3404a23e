"""The run directory's tables: attempts.csv (one row per action) and metrics.csv (success per block).

Pure Python; the node writes through these so a test can read the same files back.

- attempts.csv: one row per action the policy learned from (grasps and pushes; `primitive` tells),
  appended and flushed as it happens. On resume it is cut back to the checkpoint's last action, so a
  crash between checkpoints does not leave rows the resumed run will write again.
- metrics.csv: the targeted-grasping report's format `algo,ts,#episodes,success`: one row per block of
  `block` grasp attempts, ts = grasp attempts so far, success = the block's success ratio (targeted
  mode: target hits / attempts). Rewritten whole (temporary file + rename) when a block completes.
"""

from __future__ import annotations

import csv
import io
import os
from collections import deque
from pathlib import Path

from cell_contract.files import atomic_write_text

ATTEMPT_FIELDS = (
    "action", "attempt", "primitive", "executed", "x", "y", "z", "yaw", "rotation", "row", "col", "explored",
    "q_value", "success", "reward", "label", "target_shape", "target_hit", "changed", "scene_reset", "epsilon",
    "loss", "replay_loss", "replay_size", "replay", "decision_ms", "update_ms", "stamp_ns", "wall_time",
)
METRICS_FIELDS = ("algo", "ts", "#episodes", "success")


def _truthy(text: str) -> bool:
    return str(text).strip().lower() in ("1", "true", "1.0")


class AttemptLog:
    """attempts.csv, append-only with resume truncation."""

    def __init__(self, path: str | os.PathLike, keep_actions: int | None = None) -> None:
        """Open `path` for appending; with `keep_actions`, first drop rows whose action is beyond it
        (None: start a new file, replacing any old one)."""
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        kept: list[dict] = []
        if keep_actions is not None and self.path.exists():
            with open(self.path, newline="") as handle:
                for row in csv.DictReader(handle):
                    try:
                        if int(row["action"]) <= keep_actions:
                            kept.append(row)
                    except (KeyError, TypeError, ValueError):
                        continue  # a torn last line from a crash
        self.rows_kept = kept
        atomic_write_text(self.path, _csv_text(ATTEMPT_FIELDS, kept))
        self._handle = open(self.path, "a", newline="")
        self._writer = csv.DictWriter(self._handle, fieldnames=ATTEMPT_FIELDS, extrasaction="ignore")

    def write(self, row: dict) -> None:
        self._writer.writerow({k: _cell(v) for k, v in row.items()})
        self._handle.flush()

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


def _csv_text(fields, rows) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=fields, extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    return buffer.getvalue()
