"""When a command publisher may speak: enough subscribers, each matched long enough to hear it.

A reliable, volatile DDS writer counts a reader as matched as soon as it has discovered it, but the reader
may not have discovered the writer yet; a sample published in that window is lost without a trace (Fast
DDS's volatile reader starts after what the writer had already sent). A command lost that way costs the
cell a whole outcome timeout. It happens where both ends are young: a policy started beside running cells,
a sim restarted under a running learner. So a command waits until its newest subscriber has been known for
`LISTENER_GRACE_S`: a margin for the other side to match back, paid once per new subscriber. A command
lost all the same is still caught by the sender's outcome timeout.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

LISTENER_GRACE_S = 1.0
UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"  # rmw's name for a reader whose node it has not heard of yet
UNSETTLED_REREAD_S = 0.5


@dataclass
class _TopicListeners:
    count: int  # matched subscriptions when the graph was last read
    nodes: dict  # subscription GID -> the name of its node
    first_seen: dict  # subscription GID -> when it was first seen
    rose_at: float  # the last rise of the count that showed no new GID in the graph (the newcomer is unnamed)
    read_at: float  # when the graph was read


class ListenerGate:
    """`ready(publisher, minimum, node)`: at least `minimum` subscribers and, if `node` is given, one of a
    node of that name (or of a node the graph cannot name yet), the newest known for `grace_s`;
    `endpoints(publisher, node)`: those subscriptions' GIDs.

    The graph is read when the publisher's matched count changes or it lists fewer readers, and at most
    every UNSETTLED_REREAD_S while it lists more, or one without its node's name (commands go out several
    times a second; the count is a cheap read, the graph query is not).
    """

    def __init__(self, node, grace_s: float = LISTENER_GRACE_S, clock=time.monotonic) -> None:
        self._node = node
        self.grace_s = grace_s
        self._clock = clock
        self._topics: dict[str, _TopicListeners] = {}

    def _listeners(self, publisher) -> _TopicListeners:
        count, topic = publisher.get_subscription_count(), publisher.topic_name
        known = self._topics.get(topic)
        now = self._clock()
        # the graph and the matching are learnt apart: a matched reader not listed yet is read again at
        # once; one listed after it left, or listed without its node's name (which rmw can take many seconds
        # to learn), now and then
        if known is not None and known.count == count and len(known.nodes) >= count:
            settled = len(known.nodes) == count and UNKNOWN_NODE not in known.nodes.values()
            if settled or now - known.read_at < UNSETTLED_REREAD_S:
                return known
        nodes = {bytes(info.endpoint_gid): info.node_name for info in self._node.get_subscriptions_info_by_topic(topic)}
        before = known.first_seen if known is not None else {}
        first_seen = {gid: before.get(gid, now) for gid in nodes}
        unnamed_rise = count > (known.count if known is not None else 0) and not set(nodes) - set(before)
        rose_at = now if unnamed_rise else (known.rose_at if known is not None else -float("inf"))
        known = self._topics[topic] = _TopicListeners(count, nodes, first_seen, rose_at, now)
        return known

    def nodes(self, publisher) -> dict:
        """Subscription GID -> node name, as last read from the graph."""
        return dict(self._listeners(publisher).nodes)

    def endpoints(self, publisher, node: str | None = None) -> frozenset:
        """The GIDs of the topic's subscriptions (those of nodes named `node`, or of nodes not named yet)."""
        return _of_node(self._listeners(publisher), node)

    def ready(self, publisher, minimum: int = 1, node: str | None = None) -> bool:
        known = self._listeners(publisher)
        if known.count < max(1, minimum):
            return False
        gids = _of_node(known, node)
        if node is not None and not gids:
            return False
        newest = max([known.first_seen[gid] for gid in gids] + [known.rose_at])
        return self._clock() - newest >= self.grace_s


def _of_node(known: _TopicListeners, node: str | None) -> frozenset:
    return frozenset(gid for gid, name in known.nodes.items() if node is None or name in (node, UNKNOWN_NODE))
