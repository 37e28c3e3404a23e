"""QoS profiles of the cell: every publisher RELIABLE; latched topics TRANSIENT_LOCAL."""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


def stream_qos(depth: int = 5) -> QoSProfile:
    """Reliable, volatile, keep-last: images, joint states, commands."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )


def latched_qos() -> QoSProfile:
    """Reliable, transient-local, depth 1: the last value reaches late joiners."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=1,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


# Commands and outcomes are few and each one matters: a deeper queue so none is dropped.
EVENT_QUEUE_DEPTH = 20


def event_qos(depth: int = EVENT_QUEUE_DEPTH) -> QoSProfile:
    """Reliable, transient-local, keep-last `depth`: the sim's outcomes.

    A reader can match a (re)started sim's writer later than the sim's first primitive ends (discovery of a
    new participant takes from milliseconds to seconds on a loaded host); with a volatile writer those
    outcomes never reach it, and a fleet runner that counts attempts from them waits for ever. Transient
    local keeps the last `depth` outcomes for late readers. Volatile readers stay compatible and get only
    what is published after they match, as before."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )
