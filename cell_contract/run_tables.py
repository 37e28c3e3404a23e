"""A run directory's files by name, and the one reader of its tables (CSV) and documents (JSON).

The policy node writes attempts.csv and metrics.csv (`policy_node/attempt_log.py`), the cell's runner writes
outcomes.csv and summary.json (`grasp_cell/cell/run_directory.py`); whoever reads one of them back, a resumed
policy, a study, the benchmark or a plot, reads it through `read_table` / `read_document`, so every reader
sees the same rows: every value a string, as the CSV module writes it.
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

ATTEMPTS_CSV = "attempts.csv"  # one row per action the policy learned from
METRICS_CSV = "metrics.csv"  # success per block of grasp attempts (the targeted-shape paper's format)
OUTCOMES_CSV = "outcomes.csv"  # every outcome the sim published
SUMMARY_JSON = "summary.json"  # what the run did, written once it stopped


def read_table(path: str | os.PathLike) -> list[dict]:
    """The rows of a CSV table as dicts (a torn last line, from a crash, comes back with missing values as None)."""
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def commands(rows: list[dict]) -> list[tuple[str, float, float, float, float]]:
    """(primitive, x, y, z, yaw) of each row of attempts.csv or outcomes.csv, in order: what a cell sent its sim."""
    return [(r["primitive"], float(r["x"]), float(r["y"]), float(r["z"]), float(r["yaw"])) for r in rows]


def read_document(path: str | os.PathLike):
    """A JSON document (summary.json and its kind); OSError when it is missing, ValueError when it is not JSON."""
    return json.loads(Path(path).read_text())
