"""Performance figures of heightmap_node, for `grasp_cell bench` (or `python -m heightmap_node.heightmap_bench`).

- Core: the fast path (projection.Projector) against the straightforward reference
  (reference.py) on the same synthetic 640x480 frame into the default 224x224 grid; median
  milliseconds per frame, one thread (the hot path is numpy elementwise code and never calls
  BLAS or torch), after checking both give identical maps.
- Node: the real node as a subprocess in a private DDS domain; this process publishes
  CameraInfo + colour + depth frames one at a time and times, in wall-clock, the publish of
  each frame to the arrival of its /heightmap/depth (DDS both ways, decoding, projection and
  encoding included).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from cell_contract.grid import HeightmapGrid
from cell_contract.processes import stop_process_group

from .projection import Projector
from .reference import reference_heightmaps
from .synthetic import bench_scene

REPO = Path(__file__).resolve().parents[1]


def _median_ms(function, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


def core_figures(reference_repeats: int = 15, fast_repeats: int = 200) -> dict:
    color, depth, intrinsics, pose = bench_scene()
    grid = HeightmapGrid()
    projector = Projector(grid)
    start = time.perf_counter()
    fast = projector.heightmaps(color, depth, intrinsics, pose)  # builds the per-camera tables
    first_ms = 1e3 * (time.perf_counter() - start)
    ref = reference_heightmaps(color, depth, intrinsics, pose, grid)
    identical = bool(np.array_equal(fast[0], ref[0]) and np.array_equal(fast[1].view(np.uint32), ref[1].view(np.uint32)))
    reference_ms = _median_ms(lambda: reference_heightmaps(color, depth, intrinsics, pose, grid), reference_repeats)
    fast_ms = _median_ms(lambda: projector.heightmaps(color, depth, intrinsics, pose), fast_repeats)
    valid = np.isfinite(depth)
    inside = grid.workspace.contains_points(projector.points(color, depth, intrinsics, pose)[0])
    return {
        "heightmap_frame": f"{depth.shape[1]}x{depth.shape[0]} -> {grid.width}x{grid.height}",
        "heightmap_points_valid_fraction": round(float(valid.mean()), 3),
        "heightmap_points_in_workspace_fraction": round(float(inside.sum() / depth.size), 3),
        "heightmap_reference_ms_median": round(reference_ms, 3),
        "heightmap_fast_ms_median": round(fast_ms, 3),
        "heightmap_fast_first_call_ms": round(first_ms, 3),
        "heightmap_speedup": round(reference_ms / fast_ms, 1),
        "heightmap_fast_equals_reference": identical,
        "heightmap_threads": 1,
    }


def node_figures(frames: int = 30, warmup: int = 3, timeout: float = 60.0) -> dict:
    """Start heightmap_node, push `frames` frames through it one at a time, time each."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    from cell_contract import names
    from cell_contract.dds import cell_environment, private_domain_id
    from cell_contract.images import camera_info_from_intrinsics, numpy_to_image
    from cell_contract.messages import pose_stamped
    from cell_contract.qos import latched_qos, stream_qos
    from cell_contract.sim_time import to_nanoseconds, to_time_msg
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import CameraInfo, Image

    color, depth, intrinsics, pose = bench_scene()
    domain = private_domain_id()
    env = cell_environment(domain_id=domain)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    # The camera pose on /camera/pose, as the figures in msgs_doc were measured (a tf lookup adds microseconds).
    process = subprocess.Popen([sys.executable, "-m", "heightmap_node.node", "--ros-args", "-p",
                                "camera_pose_source:=topic"], cwd=REPO, env=env,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    saved = {k: os.environ.get(k) for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE",
                                            "RMW_IMPLEMENTATION")}
    for key in saved:  # this process's participant must use the same transports as the node's
        if key in env:
            os.environ[key] = env[key]
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node("heightmap_bench", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    received: dict[int, float] = {}
    status: dict[str, str] = {}
    try:
        color_pub = node.create_publisher(Image, names.COLOR_IMAGE, stream_qos())
        depth_pub = node.create_publisher(Image, names.DEPTH_IMAGE, stream_qos())
        info_pub = node.create_publisher(CameraInfo, names.COLOR_CAMERA_INFO, stream_qos())
        pose_pub = node.create_publisher(PoseStamped, names.CAMERA_POSE, latched_qos())
        node.create_subscription(Image, names.HEIGHTMAP_DEPTH,
                                 lambda m: received.setdefault(to_nanoseconds(m.header.stamp), time.perf_counter()),
                                 stream_qos())
        node.create_subscription(DiagnosticArray, "/heightmap_node/status",
                                 lambda m: status.update({kv.key: kv.value for kv in m.status[0].values}),
                                 latched_qos())
        pose_pub.publish(pose_stamped(*pose.position, quaternion=pose.quaternion))
        color_msg = numpy_to_image(color, "rgb8", frame_id=names.CAMERA_OPTICAL_FRAME)
        depth_msg = numpy_to_image(depth, "32FC1", frame_id=names.CAMERA_OPTICAL_FRAME)
        info_msg = camera_info_from_intrinsics(intrinsics, frame_id=names.CAMERA_OPTICAL_FRAME)

        deadline = time.monotonic() + timeout
        publishers = (color_pub, depth_pub, info_pub)
        while not all(p.get_subscription_count() > 0 for p in publishers) or not node.count_publishers(names.HEIGHTMAP_DEPTH):
            if time.monotonic() > deadline or process.poll() is not None:
                raise RuntimeError("heightmap_node did not come up")
            executor.spin_once(timeout_sec=0.05)

        latencies = []
        for k in range(warmup + frames):
            stamp = to_time_msg(1.0 + 0.1 * k)
            for msg in (info_msg, color_msg, depth_msg):
                msg.header.stamp = stamp
            key = to_nanoseconds(stamp)
            sent = time.perf_counter()
            info_pub.publish(info_msg)
            color_pub.publish(color_msg)
            depth_pub.publish(depth_msg)
            frame_deadline = time.monotonic() + 5.0
            while key not in received and time.monotonic() < frame_deadline:
                executor.spin_once(timeout_sec=0.002)
            if key in received and k >= warmup:
                latencies.append(1e3 * (received[key] - sent))
        for _ in range(20):  # let the 1 Hz status catch up with the last frame
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
        stop_process_group(process)
    lat = np.asarray(latencies)
    return {
        "heightmap_node_frames": f"{len(lat)}/{frames} answered, {color.shape[1]}x{color.shape[0]} rgb8 + 32FC1",
        "heightmap_node_latency_wall_ms_publish_to_receive_median": round(float(np.median(lat)), 2) if lat.size else None,
        "heightmap_node_latency_wall_ms_publish_to_receive_p90": round(float(np.percentile(lat, 90)), 2) if lat.size else None,
        "heightmap_node_processing_ms_last": float(status["last_processing_ms"]) if "last_processing_ms" in status else None,
        "heightmap_node_fastdds_profile": env.get("FASTRTPS_DEFAULT_PROFILES_FILE", "(Fast DDS defaults)"),
    }


def bench_figures(node_latency: bool = True, frames: int = 30) -> dict:
    """JSON-able figures: reference vs fast ms per 640x480 frame, speedup, node latency."""
    figures = core_figures()
    if node_latency:
        try:
            figures.update(node_figures(frames=frames))
        except Exception as error:  # a bench must still report the core figures
            figures["heightmap_node_latency_error"] = f"{type(error).__name__}: {error}"
    return figures


def main() -> int:
    print(json.dumps(bench_figures(node_latency="--no-node" not in sys.argv), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
