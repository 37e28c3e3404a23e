"""`grasp_cell view BAG` and `grasp_cell view RUN_DIR`: a recorded bag or a run directory's tables into the same
recording as a live cell (the same CellLog).

A bag's topics are matched to the cell's names by their ending, so a fleet's bag (/cell_0/..., /cell_1/...) gives
each cell its own entity tree. A run directory gives its outcomes (outcomes.csv), actions and the policy's loss and
epsilon (attempts.csv); a bag inside it (`grasp_cell run --record` writes run_dir/bag) adds the camera, heightmaps and
what else it holds. What neither has (Q maps, unless recorded) is said, and the rest is shown.
"""

from __future__ import annotations

import csv
import math
from collections import deque
from pathlib import Path

from tqdm import tqdm

from cell_contract import names
from cell_contract.outcome import ALL_OUTCOME_KEYS, outcome_from_values

from .cell_log import TOPICS, CellLog
from .coverage import TopicCoverage, missing_lines

RUN_TABLES = ("outcomes.csv", "attempts.csv")
SUCCESS_WINDOW = 50  # attempts.csv has no success rate: the last 50 grasps', as /policy/metrics's success_rate_50


def is_bag(path: Path) -> bool:
    path = Path(path)
    return path.suffix in (".mcap", ".db3") or (path.is_dir() and (path / "metadata.yaml").exists())


def is_run_dir(path: Path) -> bool:
    return Path(path).is_dir() and any((Path(path) / name).exists() for name in RUN_TABLES)


def split_topic(topic: str, relative_names) -> tuple[str, str] | None:
    """'/cell_0/heightmap/color' -> ('cell_0', 'heightmap/color'); '/heightmap/color' -> ('', ...); None if not the
    cell's. The longest matching name wins ('.../image_raw/compressed' over '.../image_raw')."""
    for name in sorted(relative_names, key=len, reverse=True):
        if topic == "/" + name or topic.endswith("/" + name):
            return topic[: -len(name) - 1].strip("/"), name
    return None


class Offline:
    """Feeds files into one CellLog per cell, created as cells turn up."""

    def __init__(self, stream, say=print) -> None:
        self.stream, self.say = stream, say
        self.cells: dict[str, CellLog] = {}
        self.coverage = TopicCoverage()

    def cell(self, root: str) -> CellLog:
        if root not in self.cells:
            self.cells[root] = CellLog(self.stream, root)
        return self.cells[root]

    def _log(self, root: str, topic: str, call, *args) -> None:
        try:
            call(*args)
        except (ValueError, KeyError, TypeError, AttributeError) as error:
            if self.coverage.rejected(root, topic, str(error)):
                self.say(f"{root + ': ' if root else ''}skipping bad /{topic}: {error}")
            return
        self.coverage.logged(root, topic)

    # --- a bag -----------------------------------------------------------------------------
    def bag(self, path: Path) -> None:
        from rosbags.highlevel import AnyReader

        relative = TOPICS
        with AnyReader([Path(path)]) as reader:
            wanted = {c.id: split_topic(c.topic, relative) for c in reader.connections}
            connections = [c for c in reader.connections if wanted[c.id] is not None]
            if not connections:
                self.say(f"{path}: none of the cell's topics in this bag")
            total = sum(c.msgcount for c in connections)
            messages = tqdm(reader.messages(connections=connections), total=total, unit="msg", desc=Path(path).name,
                            dynamic_ncols=True, leave=False)
            for connection, _, raw in messages:
                root, topic = wanted[connection.id]
                try:
                    msg = reader.deserialize(raw, connection.msgtype)
                except Exception as error:  # noqa: BLE001 - a torn or foreign message: said, and the rest goes on
                    if self.coverage.rejected(root, topic, str(error)):
                        self.say(f"{path}: cannot read /{topic}: {error}")
                    continue
                self._log(root, topic, self.cell(root).on_message, topic, msg)
        for line in missing_lines(self.coverage.missing(self.cells or {"": None}, relative), f"{path}: "):
            self.say(line)

    # --- a run directory -------------------------------------------------------------------
    def run_dir(self, path: Path) -> None:
        """Its bags first; then its tables, for what no bag had (a recorded run's outcomes and actions are in both)."""
        path = Path(path)
        bags = [p for p in sorted(path.iterdir()) if is_bag(p)]
        for bag in bags:
            self.bag(bag)
        in_bags = {key for key, n in self.coverage.counts.items() if n}
        outcomes, attempts = _rows(path / "outcomes.csv"), _rows(path / "attempts.csv")
        for row in outcomes:
            root = row.get("cell", "")
            if (root, names.OUTCOME) not in in_bags:
                self._log(root, names.OUTCOME, self._outcome, self.cell(root), row)
        recent: dict[str, deque] = {}
        for row in attempts:
            root = row.get("cell", "")
            self._log(root, "attempts.csv", self._attempt, self.cell(root), row,
                      recent.setdefault(root, deque(maxlen=SUCCESS_WINDOW)),
                      (root, names.GRASP_COMMAND) not in in_bags, (root, names.POLICY_METRICS) not in in_bags)
        kept = [b.name for b in bags] + ["outcomes.csv"] * bool(outcomes) + ["attempts.csv"] * bool(attempts)
        self.say(f"{path}: read {', '.join(kept) or 'nothing'}")
        lacking = [name for name in RUN_TABLES if not (path / name).exists()]
        if lacking:
            self.say(f"{path}: no {', '.join(lacking)}")
        if not bags:
            self.say(f"{path}: no bag, so no Q maps, camera frames, heightmaps or point cloud (a run keeps its tables; "
                     "`grasp_cell run --record` also keeps a bag, `grasp_cell run --view` a recording, view.rrd)")

    @staticmethod
    def _outcome(log: CellLog, row: dict) -> None:
        values = {k: row[k] for k in ALL_OUTCOME_KEYS if row.get(k) is not None}
        log.log_outcome(outcome_from_values(row["primitive"], row["executed"] == "1", row.get("message", ""), values,
                                            int(row.get("stamp_ns") or 0)))

    @staticmethod
    def _attempt(log: CellLog, row: dict, recent: deque, actions: bool, metrics: bool) -> None:
        """One row of attempts.csv: its action (unless a bag had the commands) and the policy's figures (unless a
        bag had /policy/metrics)."""
        stamp = int(row.get("stamp_ns") or 0)
        log.attempt = max(log.attempt, int(row.get("attempt") or 0))
        log.at(stamp)
        x, y, z, yaw = (float(row[k]) for k in ("x", "y", "z", "yaw"))
        if actions and all(math.isfinite(v) for v in (x, y, z, yaw)):
            log.log_action(row["primitive"], x, y, z, yaw)
        figures = {"attempt": row.get("attempt"), "loss": row.get("loss"), "epsilon": row.get("epsilon")}
        if row.get("primitive") == "grasp" and row.get("executed") in ("1", "true"):
            recent.append(row.get("success") in ("1", "true"))
            figures["success_rate_50"] = sum(recent) / len(recent)
        if metrics:
            log.log_metrics(figures)

def _rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))

