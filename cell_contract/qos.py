"""QoS profiles of the cell: every publisher RELIABLE; latched topics TRANSIENT_LOCAL."""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


def stream_qos(depth: int = 5) -> QoSProfile:
    """Reliable, volatile, keep-last: images, joint states, commands, outcomes."""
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
