"""Several cells at once, each on its own DDS domain: the pool that the study and the evaluation share."""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor, wait


def run_in_parallel(items: Sequence, execute: Callable[[object, threading.Event], dict], parallel: int,
                    name_of: Callable[[object], str], error_chars: int = 800) -> list[str]:
    """`execute(item, stop)` for every item, `parallel` at a time; returns 'name: error' for each that failed.

    Ctrl-C sets `stop` (every running cell stops cleanly, unstarted ones return at once), waits for them, and
    adds 'interrupted': finished runs are kept, so a rerun resumes the rest.
    """
    errors = []
    stop = threading.Event()
    with ThreadPoolExecutor(max_workers=max(1, parallel)) as pool:
        futures = [pool.submit(execute, item, stop) for item in items]
        try:
            for item, future in zip(items, futures):
                result = future.result()
                if result.get("error"):
                    errors.append(f"{name_of(item)}: {result['error'][:error_chars]}")
        except KeyboardInterrupt:
            stop.set()
            print("interrupted: stopping the running cells; finished runs are kept, rerun to resume", flush=True)
            wait(futures)
            errors.append("interrupted")
    return errors
