"""A cell's first decision held until its Q-map listeners listen (pure: no ROS).

/policy/q_maps is published only while someone subscribes (it saves a copy per decision), and a subscriber
hears only what is published after it matched. A viewer that must record every decision's Q maps (`grasp_cell
run --view`) therefore asks for `q_map_listeners` = 1: the cell's first decision waits until that many
subscribers are matched long enough to hear it (cell_contract.listeners), at most `q_map_listeners_timeout`
seconds from the first state it could have acted on. Then, or once made, nothing waits again: a viewer that
dies or leaves later costs only its own Q maps, and one that never comes costs the cell that time-out once.
With the default, 0, nothing waits.
"""

from __future__ import annotations

import time
from collections.abc import Callable


WARN_AFTER_S = 5.0  # a matching viewer is heard within about a second (the listener grace): longer is worth a warning


class FirstDecisionHold:
    """`holds(minimum, timeout_s, listening)`: True while the first decision must wait for `listening(minimum)`.

    It says that it waits (`info`), warns once if it still waits after WARN_AFTER_S, and says how the wait
    ended: the listeners came (`info`) or the time-out passed (`warn`)."""

    def __init__(self, warn: Callable[[str], None], info: Callable[[str], None],
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._warn, self._info, self._clock = warn, info, clock
        self.released = False  # the first decision may be (or was) made: nothing waits again
        self.waiting_since: float | None = None
        self.warned = False

    def holds(self, minimum: int, timeout_s: float, listening: Callable[[int], bool]) -> bool:
        if self.released:
            return False
        if minimum <= 0:
            self.released = True
            return False
        now = self._clock()
        if listening(minimum):
            self.released = True
            if self.waiting_since is not None:
                self._info(f"{minimum} Q-map listener(s) after {now - self.waiting_since:.1f} s: deciding")
            return False
        if self.waiting_since is None:
            self.waiting_since = now
            self._info(f"the first decision waits for {minimum} subscriber(s) of the Q maps (q_map_listeners), "
                       f"at most {timeout_s:g} s (q_map_listeners_timeout)")
            return True
        waited = now - self.waiting_since
        if waited >= timeout_s:
            self.released = True
            self._warn(f"no {minimum} Q-map listener(s) after {timeout_s:g} s: deciding without them (the Q maps "
                       "of decisions made before a listener matches are not sent)")
            return False
        if waited >= WARN_AFTER_S and not self.warned:
            self.warned = True
            self._warn(f"the first decision has waited {waited:.0f} s for {minimum} Q-map listener(s); it is made "
                       f"without them {timeout_s - waited:.0f} s from now")
        return True
