"""The `main()` every node shares: init, spin, clean shutdown on Ctrl-C or SIGTERM."""

from __future__ import annotations

import signal
import sys
import traceback

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

from .allocator import keep_freed_memory


def run_node(node_factory, args=None, description: str = "") -> int:
    """Create the node with `node_factory()`, spin until interrupted, always clean up.

    `-h`/`--help` before any `--ros-args` prints `description` and exits without starting ROS.

    SIGTERM is handled like Ctrl-C, so a supervisor (grasp_cell run, a launch file) stopping
    the node still runs its shutdown path (checkpoints, bag closing).
    """
    argv = list(sys.argv if args is None else args)
    own_args = argv[1: argv.index("--ros-args")] if "--ros-args" in argv else argv[1:]
    if "-h" in own_args or "--help" in own_args:
        print(description.strip() or node_factory.__doc__ or "")
        print("\nROS arguments: --ros-args -p name:=value | --params-file FILE (see msgs_doc/)")
        return 0
    # rclpy's own SIGINT/SIGTERM handler shuts the context down (spin ends, the finally block
    # below runs) and then chains to the Python handler found at init: make that a no-op, so no
    # late KeyboardInterrupt can land in the middle of on_shutdown (a checkpoint being written).
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: None)
    keep_freed_memory()  # large tensors and images reused, not page-faulted afresh each time (allocator.py)
    rclpy.init(args=argv)
    node = None
    try:
        node = node_factory()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as error:
        if rclpy.ok():
            raise
        # The signal shut the context down while a callback was still running: its next publish
        # raises ("publisher's context is invalid"). That is the stop, not a failure. Anything else
        # (e.g. raised by the work a callback finishes after such a publish) is a failure at the stop.
        if node is not None and isinstance(error, _rclpy.RCLError):
            node.get_logger().info(f"stopped while a callback ran ({type(error).__name__}: {error})")
        elif node is not None:
            node.get_logger().error(f"stopped while a callback ran, which failed:\n{traceback.format_exc()}")
    finally:
        # rclpy's handler resets SIGINT/SIGTERM to the default once it has fired, so a second
        # signal (a supervisor stopping the group, then each process) would kill the process in
        # the middle of on_shutdown's checkpoint. Ignore both from here; SIGKILL still works.
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, signal.SIG_IGN)
        if node is not None:
            shutdown = getattr(node, "on_shutdown", None)
            if shutdown is not None:
                shutdown()
            node.destroy_node()
        if rclpy.ok():
            rclpy.try_shutdown()
    return 0
