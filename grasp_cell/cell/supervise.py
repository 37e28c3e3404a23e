"""The one supervision loop of every way a cell runs: `run_cell`, `run_fleet`, and through them `evaluate`, the
studies and the benches.

`supervise` launches the process groups, spins the outcome monitor with a progress bar until the run's count is
reached, stops on a dead process, a stall or a stop request, and always tears everything down. What differs
between a cell and a fleet is what it counts (`Watch`) and the jobs a fleet adds to every turn (`Hook`: the kill
drill, resource sampling).
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from tqdm import tqdm

from .launcher import CellProcesses
from .monitor import OutcomeMonitor

STALL_TIMEOUT_S = 180.0  # no progress for this long = the cell is stuck; stop and say so
SPIN_S = 0.2  # the monitor spins this long a turn
SETTLE_S = 0.5  # after the stop: outcomes already on the wire
_ENV_PREFIXES = ("ROS_", "RMW_", "FASTRTPS")


def export_dds_environment(env: dict) -> None:
    """This process joins the cell's domain as its nodes do (the monitor, the recorder)."""
    os.environ.update({k: v for k, v in env.items() if k.startswith(_ENV_PREFIXES)})


def wait_for_publishers(monitor: OutcomeMonitor, watched, groups: Sequence[CellProcesses], timeout_s: float,
                        listened=()) -> list:
    """Spin until every (node, topic) of `watched` sees a publisher and every (node, topic) of `listened` a
    subscriber (a viewer); the topics still missing after `timeout_s` ([] as soon as a process died: the loop
    reports it with its log)."""
    deadline = time.monotonic() + timeout_s
    missing = [topic for _, topic in (*watched, *listened)]
    while time.monotonic() < deadline:
        missing = [topic for node, topic in watched if node.count_publishers(topic) == 0]
        missing += [topic for node, topic in listened if node.count_subscribers(topic) == 0]
        if not missing or any(group.dead() for group in groups):
            return []
        monitor.spin_for(0.1)  # the policy may be acting already: its outcomes count from the first
    return missing


def _exited(group: CellProcesses, name: str) -> str:
    return f"{name} exited:\n{group.log_tail(name)}"


@dataclass
class Watch:
    """What a supervised run counts: `done()` of `total` units on the bar; `progress()` grows while the cell
    works, and STALL_TIMEOUT_S without growth (once `stall_armed()`) ends the run with `stall_error(seconds)`."""
    desc: str
    total: int
    done: Callable[[], int]
    progress: Callable[[], int]
    figures: Callable[[float], dict]  # the bar's figures, given the seconds since the start
    stall_error: Callable[[float], str]
    unit: str = "grasp"
    initial: int = 0
    position: int = 0
    show_progress: bool = True
    stall_armed: Callable[[], bool] = lambda: True
    dead_error: Callable[[CellProcesses, str], str] = _exited


class Hook:
    """A job added to every turn of the loop."""

    def pending(self) -> bool:
        """Work left that keeps the loop going after the count is reached."""
        return False

    def spin(self, monitor: OutcomeMonitor) -> bool:
        """Spin the monitor this turn in the hook's own way; False: the plain spin."""
        return False

    def turn(self, elapsed_s: float) -> None:
        """After the monitor spun, with the seconds since the start."""


@dataclass
class Supervised:
    error: str | None
    wall_s: float
    exit_codes: dict[str, int]
    started: float = 0.0  # time.monotonic() when the run's clock started (wall_s counts from it)


def supervise(groups: Sequence[CellProcesses], monitor: OutcomeMonitor, watch: Watch, launch: Callable[[], None],
              stop: threading.Event | None = None, hooks: Sequence[Hook] = (), settle: Callable[[], None] | None = None,
              teardown: Callable[[], None] | None = None, clock_after_launch: bool = False) -> Supervised:
    """Launch, watch and stop one run. The clock starts before `launch` (or, `clock_after_launch`, once it
    returned); `settle` runs after a run that ended without error, `teardown` after the groups stopped and the
    monitor closed, whatever happened."""
    start = time.monotonic()
    error = None
    try:
        launch()
        if clock_after_launch:
            start = time.monotonic()
        error = _watch(groups, monitor, watch, stop, hooks, start)
        if error is None and settle is not None:
            settle()
    except KeyboardInterrupt:
        error = "interrupted"
    finally:
        wall = time.monotonic() - start
        exit_codes = {}
        for group in groups:
            for node, code in group.stop().items():
                exit_codes[f"{group.namespace}/{node}" if group.namespace else node] = code
        monitor.spin_for(SETTLE_S)
        monitor.close()
        if teardown is not None:
            teardown()
    return Supervised(error, wall, exit_codes, start)


def _watch(groups, monitor: OutcomeMonitor, watch: Watch, stop, hooks: Sequence[Hook], start: float) -> str | None:
    """The loop: the reason it stopped early, or None once the count was reached."""
    heard, progress, last_progress = 0, watch.progress(), start
    with tqdm(total=watch.total, initial=min(watch.initial, watch.total), unit=watch.unit, desc=watch.desc,
              dynamic_ncols=True, position=watch.position, disable=not watch.show_progress, leave=True) as bar:
        while watch.done() < watch.total or any(hook.pending() for hook in hooks):
            if stop is not None and stop.is_set():
                return "interrupted"
            if not any(hook.spin(monitor) for hook in hooks):
                monitor.spin_for(SPIN_S)
            now = time.monotonic()
            if len(monitor.outcomes) > heard:
                heard = len(monitor.outcomes)
                if watch.progress() > progress:
                    progress, last_progress = watch.progress(), now
                bar.update(watch.done() - bar.n)
                bar.set_postfix(**watch.figures(max(now - start, 1e-9)))
            for hook in hooks:
                hook.turn(now - start)
            dead = [(group, name) for group in groups for name in group.dead()]
            if dead:
                return watch.dead_error(*dead[0])
            if watch.stall_armed() and now - last_progress > STALL_TIMEOUT_S:
                return watch.stall_error(STALL_TIMEOUT_S)
    return None


def report_missing(command: str, missing: list, timeout_s: float) -> None:
    if missing:
        print(f"{command}: no publisher (or viewer) of {missing} seen after {timeout_s:.0f} s; early outcomes may be "
              "missed",
              file=sys.stderr)
