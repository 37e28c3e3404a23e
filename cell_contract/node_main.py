"""The `main()` every node shares: init, spin, clean shutdown on Ctrl-C or SIGTERM."""

from __future__ import annotations

import signal
import sys

import rclpy
from rclpy.executors import ExternalShutdownException


def run_node(node_factory, args=None) -> int:
    """Create the node with `node_factory()`, spin until interrupted, always clean up.

    SIGTERM is handled like Ctrl-C, so a supervisor (grasp_cell run, a launch file) stopping
    the node still runs its shutdown path (checkpoints, bag closing).
    """
    rclpy.init(args=sys.argv if args is None else args)
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    node = None
    try:
        node = node_factory()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            shutdown = getattr(node, "on_shutdown", None)
            if shutdown is not None:
                shutdown()
            node.destroy_node()
        if rclpy.ok():
            rclpy.try_shutdown()
    return 0
