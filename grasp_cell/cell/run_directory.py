"""A run directory (runs/<name>/): its paths, the resume check, and the one reader and writer of its tables.

The runner (`run_cell`, `run_fleet`) writes outcomes.csv and summary.json; the policy node writes attempts.csv
and metrics.csv (`policy_node/attempt_log.py`). Everything that reads them back (a resumed run, `evaluate`, the
studies, the benches) does so here, over `cell_contract.run_tables`.
"""

from __future__ import annotations

from pathlib import Path

from cell_contract.files import atomic_write_csv, atomic_write_json
from cell_contract.names import LEARNER_FILE
from cell_contract.outcome import ALL_OUTCOME_KEYS
from cell_contract.run_tables import (ATTEMPTS_CSV, METRICS_CSV, OUTCOMES_CSV, SUMMARY_JSON, read_document,
                                      read_table)

OUTCOME_COLUMNS = ("primitive", "executed", "message", "stamp_ns", *ALL_OUTCOME_KEYS)


def outcome_rows(outcomes) -> list[dict]:
    """Outcomes as outcomes.csv rows: every value a string, as the file reads back."""
    return [{"primitive": o.primitive, "executed": str(int(o.executed)), "message": o.message,
             "stamp_ns": str(o.stamp_ns), **o.to_values()} for o in outcomes]


def is_executed_grasp(row: dict) -> bool:
    """An outcomes.csv row of a grasp attempt the sim executed (not a push, not a rejected command)."""
    return row["primitive"] == "grasp" and row["executed"] == "1"


def executed_grasps(rows: list[dict], cell: str | None = None) -> list[dict]:
    """The outcomes.csv rows of executed grasp attempts, in order (of one fleet cell's, with `cell`)."""
    return [r for r in rows if is_executed_grasp(r) and (cell is None or r.get("cell") == cell)]


def grasp_successes(rows: list[dict]) -> list[float]:
    """0/1 per executed grasp attempt, in order."""
    return [1.0 if r["success"] == "true" else 0.0 for r in executed_grasps(rows)]


class RunDirectory:
    """runs/<name>/ of one run (a cell, a fleet, a study's step): where each of its files is."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.outcomes_csv = self.path / OUTCOMES_CSV
        self.attempts_csv = self.path / ATTEMPTS_CSV
        self.metrics_csv = self.path / METRICS_CSV
        self.summary_json = self.path / SUMMARY_JSON
        self.logs = self.path / "logs"

    def claim(self, resume: bool) -> None:
        """Create the directory; one that holds an earlier run is only taken over with `resume`."""
        if self.path.exists() and not resume and any(self.path.iterdir()):
            raise SystemExit(f"{self.path} exists; pass --resume to continue it or --name for a new run")
        self.path.mkdir(parents=True, exist_ok=True)

    def forget_learner_stats(self) -> None:
        """An earlier leg's learner.json goes: this leg's policy writes its own."""
        (self.path / LEARNER_FILE).unlink(missing_ok=True)

    # --- reading --------------------------------------------------------------------------------
    def read_outcomes(self, missing_ok: bool = False) -> list[dict]:
        if missing_ok and not self.outcomes_csv.exists():
            return []
        return read_table(self.outcomes_csv)

    def read_attempts(self, missing_ok: bool = False) -> list[dict]:
        if missing_ok and not self.attempts_csv.exists():
            return []
        return read_table(self.attempts_csv)

    def read_summary(self) -> dict:
        """summary.json (OSError when there is none, ValueError when it is not JSON)."""
        return read_document(self.summary_json)

    def summary_or_none(self) -> dict | None:
        """summary.json, or None when there is none or it is unreadable."""
        try:
            return self.read_summary()
        except (OSError, ValueError):
            return None

    def learner_stats(self) -> dict | None:
        """What the policy's learner thread reached (its replay ratio and backlog), as it wrote it at shutdown."""
        try:
            return read_document(self.path / LEARNER_FILE)
        except (OSError, ValueError):
            return None

    # --- writing --------------------------------------------------------------------------------
    def write_outcomes(self, rows: list[dict], columns=None) -> None:
        """outcomes.csv, whole; without `columns` (the header of the rows themselves) nothing when no row."""
        if columns is None and not rows:
            return
        atomic_write_csv(self.outcomes_csv, list(columns) if columns is not None else list(rows[0]), rows)

    def write_summary(self, summary: dict, name: str = SUMMARY_JSON) -> None:
        atomic_write_json(self.path / name, summary, default=str)
