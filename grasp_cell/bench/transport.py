"""DDS transport figures: one 640x480 rgb8 Image between two processes, with Fast DDS
defaults and with the cell's shared-memory profile (config/fastdds_shm.xml).

The echo process republishes every image it gets; one-way latency = round trip / 2.
"""

from __future__ import annotations

import os
import signal
import statistics
import subprocess
import sys
import time

import numpy as np

from cell_contract.dds import cell_environment, fastdds_profile_path, private_domain_id

PING, PONG = "/bench/ping", "/bench/pong"


def _echo() -> None:
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from sensor_msgs.msg import Image

    from cell_contract.qos import stream_qos

    rclpy.init()
    node = rclpy.create_node("bench_echo")
    pong = node.create_publisher(Image, PONG, stream_qos(2))
    node.create_subscription(Image, PING, pong.publish, stream_qos(2))
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass


def _round_trips(env: dict, count: int, width: int, height: int) -> list[float]:
    import rclpy
    from rclpy.context import Context
    from sensor_msgs.msg import Image

    from cell_contract.images import numpy_to_image
    from cell_contract.qos import stream_qos

    echo = subprocess.Popen([sys.executable, "-m", "grasp_cell.bench.transport", "echo"], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    saved = dict(os.environ)
    os.environ.update(env)  # Fast DDS reads the profile variable when the participant starts
    if "FASTRTPS_DEFAULT_PROFILES_FILE" not in env:
        os.environ.pop("FASTRTPS_DEFAULT_PROFILES_FILE", None)
    context = Context()
    try:
        rclpy.init(context=context)
        node = rclpy.create_node("bench_ping", context=context)
        received = []
        node.create_subscription(Image, PONG, lambda m: received.append(time.perf_counter()), stream_qos(2))
        ping = node.create_publisher(Image, PING, stream_qos(2))
        image = numpy_to_image(np.random.default_rng(0).integers(0, 255, (height, width, 3), dtype=np.uint8), "rgb8")
        deadline = time.monotonic() + 30
        while ping.get_subscription_count() == 0 or node.count_publishers(PONG) == 0:
            _spin(node, context, 0.05)
            if time.monotonic() > deadline:
                raise RuntimeError("echo process never matched")
        _spin(node, context, 0.5)
        trips = []
        for i in range(count + 3):  # 3 warm-up trips
            start = time.perf_counter()
            before = len(received)
            ping.publish(image)
            while len(received) == before and time.perf_counter() - start < 5:
                _spin(node, context, 0.001)
            if i >= 3 and len(received) > before:
                trips.append(received[-1] - start)
        node.destroy_node()
        return trips
    finally:
        rclpy.try_shutdown(context=context)
        os.environ.clear()
        os.environ.update(saved)
        _stop(echo)


def _stop(process: subprocess.Popen, timeout: float = 10.0) -> None:
    """SIGINT (rclpy's own clean stop), then SIGKILL if it lingers: the echo never outlives the figure."""
    process.send_signal(signal.SIGINT)
    try:
        process.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


def _spin(node, context, timeout: float) -> None:
    from rclpy.executors import SingleThreadedExecutor

    executor = getattr(node, "_bench_executor", None)
    if executor is None:
        executor = node._bench_executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
    executor.spin_once(timeout_sec=timeout)


def bench_figures(count: int = 30, width: int = 640, height: int = 480) -> dict:
    domain = private_domain_id()
    shm = cell_environment(domain)
    defaults = dict(shm)
    defaults.pop("FASTRTPS_DEFAULT_PROFILES_FILE", None)
    for env in (shm, defaults):
        env["PYTHONPATH"] = os.pathsep.join(sys.path)
    figures = {}
    for label, env in (("fastdds_defaults", defaults), ("shm_profile", shm)):
        trips = _round_trips(env, count, width, height)
        figures[label] = round(1e3 * statistics.median(trips) / 2, 2) if trips else None
    return {
        "image_one_way_ms_640x480_rgb8": {
            "value": figures["shm_profile"], "reference": figures["fastdds_defaults"],
            "reference_note": "same image, same machine, Fast DDS default transports (this run)",
            "profile": str(fastdds_profile_path()), "trips": count,
        },
    }


if __name__ == "__main__":
    if sys.argv[1:] == ["echo"]:
        _echo()
