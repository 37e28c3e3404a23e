"""DDS liveliness: a node that stopped answering (stopped by a signal or a debugger, or cut off by the network)
told apart from one that is only slow.

The writers that other nodes watch offer a liveliness lease (`offer_liveliness`): the sim's outcomes, the
heightmap node's status, the policy's metrics. The lease is AUTOMATIC, asserted by the DDS middleware's own
threads, so a primitive that takes long or a decision that holds the interpreter does not lapse it; a stopped
process (SIGSTOP, a breakpoint) or a cut link does. A watcher (`LivelinessWatch`) subscribes to that one small
topic with a requested lease of WATCH_LEASE_S and learns when the writer lapses and when it is back. DDS
delivers the lapse about WATCH_LEASE_S after the writer's last assertion (the reader's lease governs it) and
the return as soon as an assertion arrives again.

A slow node keeps its liveliness and its answer is merely late; a hung or cut-off node loses it. A killed
node loses it too, and DDS drops its endpoints only when its participant's lease (20 s by default) ends:
that is how the policy tells a restarted sim from a stopped one (policy_node.cell_port).
"""

from __future__ import annotations

import time
from collections.abc import Callable

from rclpy.duration import Duration
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy

OFFERED_LEASE_S = 1.0  # what the watched writers promise: an assertion at least this often
WATCH_LEASE_S = 2.0  # what a watcher requests: a writer silent this long is not alive (>= the offered lease)


def offer_liveliness(profile: QoSProfile) -> QoSProfile:
    """`profile` with an automatic liveliness lease of OFFERED_LEASE_S. Readers that request no lease (every
    reader of the cell but the watchers) stay compatible."""
    profile.liveliness = LivelinessPolicy.AUTOMATIC
    profile.liveliness_lease_duration = Duration(seconds=OFFERED_LEASE_S)
    return profile


def watch_qos() -> QoSProfile:
    """A watcher's reader: best effort and volatile (compatible with every writer of the topic that offers a
    lease), depth 1 (it reads nothing), lease WATCH_LEASE_S."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE, liveliness=LivelinessPolicy.AUTOMATIC,
                      liveliness_lease_duration=Duration(seconds=WATCH_LEASE_S))


class LivelinessWatch:
    """Whether the node behind `topic` is alive, from the liveliness events of a reader of it.

    `what` names the node in the log lines ("cell_0: grasp_sim_node"). `lapsed` is true only once the writer
    was alive and is not: a topic nobody ever published with a lease (a test probe, an older node) is never
    reported. A writer that offers no lease cannot match the watcher's reader; that is not an error."""

    def __init__(self, node, msg_type, topic: str, what: str,
                 on_change: Callable[[bool], None] | None = None) -> None:
        self.node, self.topic, self.what = node, topic, what
        self.on_change = on_change
        self.alive = False
        self.seen = False  # alive at least once
        self.lost_at: float | None = None  # monotonic time the lapse was reported
        self.lapses = 0
        self.last_lapse_s = 0.0  # how long the last lapse lasted (from the writer's last sign of life)
        events = SubscriptionEventCallbacks(liveliness=self._on_liveliness, incompatible_qos=lambda info: None)
        self.subscription = node.create_subscription(msg_type, topic, lambda msg: None, watch_qos(),
                                                     event_callbacks=events)

    @property
    def lapsed(self) -> bool:
        """Alive once, silent now (stopped, hung or cut off); a writer its node closed is not lapsed."""
        return self.seen and not self.alive

    def silent_for(self) -> float:
        """Seconds since the writer's last sign of life (0 while alive)."""
        return time.monotonic() - self.lost_at + WATCH_LEASE_S if self.lapsed and self.lost_at else 0.0

    def describe(self) -> str:
        """For a time-out's log line: whether the node behind it is hung or merely slow."""
        if self.lapsed:
            return f"{self.what} not alive for {self.silent_for():.0f} s: stopped or cut off, not slow"
        return f"{self.what} alive: slow, not hung" if self.seen else f"{self.what}: liveliness unknown"

    def _on_liveliness(self, info) -> None:
        alive = info.alive_count > 0
        if alive == self.alive:
            return
        self.alive = alive
        log = self.node.get_logger()
        topic = self.subscription.topic_name
        if not alive and info.not_alive_count == 0:
            # the writer is gone, not silent: its node closed it (a clean stop) or DDS dropped its participant
            self.seen = False
            self.lost_at = None
        elif not alive:
            self.lost_at = time.monotonic()
            self.lapses += 1
            log.warn(f"{self.what}: no DDS liveliness on {topic} for {WATCH_LEASE_S:.0f} s: "
                     "stopped, hung or cut off (a slow node stays alive)")
        elif self.lost_at is not None:
            self.last_lapse_s = time.monotonic() - self.lost_at + WATCH_LEASE_S
            self.lost_at = None
            log.info(f"{self.what} back after {self.last_lapse_s:.1f} s without liveliness")
        self.seen = self.seen or alive
        if self.on_change is not None:
            self.on_change(alive)
