"""What every fault test checks once the fault is over: the learner's record against the sim's own outcomes.

`assert_learnt_once_and_in_order(rows, outcomes)`: every attempts.csv row is one outcome the sim published
(its stamp, primitive and position), no outcome is learnt twice, s' lies between this outcome and the sim's
next one, and s is no older than the sim's previous outcome (a command decided on a state from before the
last action would be learnt against a scene that had moved on)."""

from __future__ import annotations

import csv
import math
import os
import signal
import time
from pathlib import Path

from cell_contract.outcome import Outcome, from_status
from cell_contract.sim_time import to_nanoseconds

POSE_TOLERANCE_M = 1e-4


def read_rows(path: Path, cell: str | None = None) -> list[dict]:
    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    return [row for row in rows if cell is None or row.get("cell") == cell]


def outcomes_of(messages) -> list[Outcome]:
    """The DiagnosticArray messages a probe collected on an outcome topic, as outcomes (in arrival order)."""
    return [from_status(status, to_nanoseconds(msg.header.stamp)) for msg in messages for status in msg.status]


def outcomes_from_rows(rows: list[dict]) -> list[Outcome]:
    """outcomes.csv rows (a runner's record of what the sim published) as outcomes."""
    return [Outcome(primitive=r["primitive"], executed=r["executed"] == "1", x=float(r["x"]), y=float(r["y"]),
                    stamp_ns=int(r["stamp_ns"])) for r in rows]


def _same(row: dict, outcome: Outcome) -> bool:
    return (int(row["outcome_stamp_ns"]) == outcome.stamp_ns and row["primitive"] == outcome.primitive
            and math.isclose(float(row["x"]), outcome.x, abs_tol=POSE_TOLERANCE_M)
            and math.isclose(float(row["y"]), outcome.y, abs_tol=POSE_TOLERANCE_M))


def assert_learnt_once_and_in_order(rows: list[dict], outcomes: list[Outcome]) -> None:
    assert rows, "nothing was learnt"
    published = sorted({(o.stamp_ns, o.primitive, round(o.x, 6), round(o.y, 6)): o for o in outcomes}.values(),
                       key=lambda o: o.stamp_ns)
    matched: list[int] = []
    for row in rows:
        found = [k for k, outcome in enumerate(published) if _same(row, outcome)]
        assert len(found) == 1, f"attempts.csv row {row['action']} matches {len(found)} of the sim's outcomes: {row}"
        matched.append(found[0])
    assert len(set(matched)) == len(matched), f"an outcome was learnt twice: {sorted(matched)}"
    assert matched == sorted(matched), "steps were learnt out of the order the sim executed them"
    executed = [o.stamp_ns for o in published if o.executed]  # the actions that changed (or could change) the scene
    for row, k in zip(rows, matched):
        state, outcome = int(row["stamp_ns"]), published[k].stamp_ns
        before = [t for t in executed if t < outcome]
        if before:
            assert state >= before[-1], f"row {row['action']} decided on a state from before the sim's last action"
        if row["executed"] == "1":
            assert state < outcome, row
            if row["next_stamp_ns"]:
                after, later = int(row["next_stamp_ns"]), [t for t in executed if t > outcome]
                assert after >= outcome, f"row {row['action']}: s' from before its outcome"
                if later:
                    assert after < later[0], f"row {row['action']}: s' from after the next action"


def pause(pid: int) -> float:
    """SIGSTOP a node's process group (the node hangs: alive to the kernel, silent on the network)."""
    os.killpg(pid, signal.SIGSTOP)
    return time.monotonic()


def resume(pid: int) -> float:
    os.killpg(pid, signal.SIGCONT)
    return time.monotonic()


def text_of(path: Path) -> str:
    return path.read_text(errors="replace") if path.exists() else ""
