"""The policy's service over DDS: the call of /policy/get_action_candidates against the decision it runs.

A policy_node subprocess (the shipped network, frozen, not driving a cell) gets one 224 x 224 heightmap pair;
this process then calls the service on it, for the latest state (the request carries no heightmaps) and with the
heightmaps sent in the request. Each response names its own ranking time (`decision_ms`, the forward pass and
the arg-maxes, timed inside the node), so the reference, decision + SERVICE_MARGIN_MS, comes from the same calls.
"""

from __future__ import annotations

import os
import statistics
import sys
import tempfile
import time

from cell_contract.dds import cell_environment, private_domain_id
from cell_contract.processes import stop_process_group

SERVICE_MARGIN_MS = 10.0  # target: a call answers within one decision plus this, over DDS on one machine


def _call_times(client, node, executor, request, count: int) -> tuple[list[float], list[float]]:
    calls, decisions = [], []
    for i in range(count + 2):  # 2 warm-up calls
        start = time.perf_counter()
        future = client.call_async(request)
        while not future.done() and time.perf_counter() - start < 60:
            executor.spin_once(timeout_sec=0.001)
        response = future.result() if future.done() else None
        if response is None or not response.success:
            raise RuntimeError(f"the service did not answer: {response.message if response else 'no response'}")
        if i >= 2:
            calls.append((time.perf_counter() - start) * 1e3)
            decisions.append(float(response.decision_ms))
    return calls, decisions


def _figure(calls: list[float], decisions: list[float], what: str) -> dict:
    call, decision = statistics.median(calls), statistics.median(decisions)
    return {"value": round(call, 1), "reference": round(decision + SERVICE_MARGIN_MS, 1), "comparison": "<=",
            "ok": call <= decision + SERVICE_MARGIN_MS, "decision_ms_median": round(decision, 1),
            "overhead_ms_median": round(statistics.median(c - d for c, d in zip(calls, decisions)), 1),
            "calls": len(calls),
            "reference_note": f"target: the median decision of the same calls ({what}), timed in the node, plus "
                              f"{SERVICE_MARGIN_MS:.0f} ms"}


def bench_figures(count: int = 10, model: str = "default") -> dict:
    import subprocess

    import rclpy
    from grasp_cell_interfaces.srv import GetActionCandidates
    from nav_msgs.msg import MapMetaData
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import Image

    from cell_contract import names
    from cell_contract.grid import HeightmapGrid, Workspace
    from cell_contract.images import numpy_to_image
    from cell_contract.listeners import ListenerGate
    from cell_contract.messages import grid_to_metadata
    from cell_contract.qos import latched_qos, stream_qos
    from cell_contract.sim_time import to_time_msg
    from policy_node.policy_bench import synthetic_tabletop

    env = cell_environment(private_domain_id())
    env["PYTHONPATH"] = os.pathsep.join(sys.path)
    run_dir = tempfile.mkdtemp(prefix="grasp_cell_service_bench_")
    command = [sys.executable, "-m", "policy_node.node", "--ros-args", "-p", f"init_checkpoint:={model}",
               "-p", "eval:=true", "-p", "drive_cell:=false", "-p", f"run_dir:={run_dir}", "-p", "request_frame_after:=0.0"]
    policy = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              start_new_session=True)
    saved = dict(os.environ)
    os.environ.update(env)
    context = Context()
    try:
        rclpy.init(context=context)
        node = rclpy.create_node("bench_service_client", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        grid = HeightmapGrid(Workspace(), 0.002)
        node.create_publisher(MapMetaData, names.HEIGHTMAP_METADATA, latched_qos()).publish(grid_to_metadata(grid))
        color_pub = node.create_publisher(Image, names.HEIGHTMAP_COLOR, stream_qos(5))
        depth_pub = node.create_publisher(Image, names.HEIGHTMAP_DEPTH, stream_qos(5))
        client = node.create_client(GetActionCandidates, "/" + names.GET_ACTION_CANDIDATES)
        gate, deadline = ListenerGate(node), time.monotonic() + 120
        while not (client.service_is_ready() and gate.ready(color_pub) and gate.ready(depth_pub)):
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() > deadline or policy.poll() is not None:
                raise RuntimeError("policy_node never offered its service")
        state = synthetic_tabletop(0)
        stamp = to_time_msg(1.0)
        color = numpy_to_image(state.color, "rgb8", stamp, names.WORLD_FRAME)
        depth = numpy_to_image(state.depth, "32FC1", stamp, names.WORLD_FRAME)
        latest = GetActionCandidates.Request()
        while True:  # until the node holds the pair
            depth_pub.publish(depth)
            color_pub.publish(color)
            future = client.call_async(latest)
            while not future.done():
                executor.spin_once(timeout_sec=0.01)
            if future.result().success:
                break
            if time.monotonic() > deadline:
                raise RuntimeError(f"the policy never took the heightmaps: {future.result().message}")
        sent = GetActionCandidates.Request(color=color, depth=depth, metadata=grid_to_metadata(grid))
        on_latest = _call_times(client, node, executor, latest, count)
        on_sent = _call_times(client, node, executor, sent, count)
        model_name = future.result().model
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
        os.environ.clear()
        os.environ.update(saved)
        stop_process_group(policy)
    return {
        "service_call_ms_median_latest_state": dict(_figure(*on_latest, "the latest state"), model=model_name),
        "service_call_ms_median_sent_heightmaps": _figure(*on_sent, "224 x 224 heightmaps in the request"),
    }
