"""cell_contract.node_main.run_node: a stop signal, however it lands, ends in on_shutdown and exit 0."""

import subprocess
import sys
import textwrap
from pathlib import Path

from cell_contract.dds import cell_environment, private_domain_id

REPO = Path(__file__).resolve().parents[2]

# A node whose timer callback is mid-publish when the signal shuts its context down: rclpy then raises
# RCLError ("publisher's context is invalid") out of spin. A second signal follows during on_shutdown.
NODE = textwrap.dedent("""
    import os, signal, sys, time
    from rclpy.node import Node
    from std_msgs.msg import String
    from cell_contract.node_main import run_node

    class Talker(Node):
        def __init__(self):
            super().__init__("talker")
            self.pub = self.create_publisher(String, "/chatter", 10)
            self.create_timer(0.2, self.tick)

        def tick(self):
            os.kill(os.getpid(), signal.SIGINT)  # as a supervisor would
            time.sleep(0.3)  # rclpy's handler shuts the context down meanwhile
            self.pub.publish(String(data="late"))

        def on_shutdown(self):
            os.kill(os.getpid(), signal.SIGINT)  # a second signal while the checkpoint would be written
            time.sleep(0.3)
            print("on_shutdown finished", flush=True)

    sys.exit(run_node(Talker, [sys.argv[0]]))
""")


def test_a_signal_during_a_publishing_callback_and_another_during_shutdown_exit_cleanly():
    env = dict(cell_environment(private_domain_id()), PYTHONPATH=str(REPO))  # the whole environment, DDS set
    result = subprocess.run([sys.executable, "-c", NODE], env=env, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-3000:]
    assert "on_shutdown finished" in result.stdout
    assert "Traceback" not in result.stderr, result.stderr[-3000:]
