"""`grasp_cell bench --fuzz N`: N malformed messages on every subscription of every node, watched from /proc.

Each node runs alone as a process on a private DDS domain (grasp_sim_node; heightmap_node; scripted_policy_node
in its `heuristic` and `colour` modes; policy_node), and a publisher in this process sends it, round after round,
one seeded malformed message per subscription (grasp_cell/bench/fuzz_messages.py, the generators the fuzz tests
use): commands with non-finite or out-of-workspace poses, images of wrong sizes and encodings and truncated data,
NaN / zero / huge camera intrinsics and grid metadata, hostile heightmaps, outcomes with garbage fields, scene
markers with NaN poses, target shapes that name none. Each round ends with a parameter call the node answers only
after it has taken what came before (the fuzz tests' barrier), so its readers are never overrun and every message
is handled. Before the first round and after the last, it reads the node's VmRSS and open file descriptors;
a node that dies is a crash. The CI's fuzz tests send 1000 per subscription; this is for 10 000 and more.

    grasp_cell bench --fuzz [N]   (default 10000)
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import MapMetaData
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage
from visualization_msgs.msg import MarkerArray

from cell_contract import names
from cell_contract.dds import cell_environment, private_domain_id
from cell_contract.grid import HeightmapGrid, Workspace
from cell_contract.images import numpy_to_image
from cell_contract.messages import grid_to_metadata

from grasp_cell.bench.fuzz_messages import (
    fuzz_camera_info, fuzz_heightmap, fuzz_image, fuzz_metadata, fuzz_outcome, fuzz_pose, fuzz_scene, fuzz_target,
    fuzz_transform,
)
from grasp_cell.bench.soak import fd_count, rss_kb
from grasp_cell.cell.launcher import CellProcesses

DEFAULT_MESSAGES = 10_000
GRID = HeightmapGrid(Workspace(), 0.002)  # the cell's default grid, which the policies start on
GOOD_METADATA = grid_to_metadata(GRID)
PROGRESS_EVERY = 500  # rounds between a line on stderr (and a liveness check)


def _color_heightmap(rng: np.random.Generator) -> Image:
    """A colour heightmap as the policy pairs it: the grid's size, now and then the wrong size or encoding."""
    if rng.random() < 0.5:
        return fuzz_image(rng, GRID.shape)
    shape = GRID.shape if rng.random() < 0.7 else (int(rng.integers(1, 300)), int(rng.integers(1, 300)))
    return numpy_to_image(rng.integers(0, 256, (*shape, 3), dtype=np.uint8), str(rng.choice(["rgb8", "bgr8"])),
                          Time(sec=int(rng.integers(0, 1000))), names.WORLD_FRAME)


def _paired(color: Callable, depth: Callable):
    """Colour and depth heightmaps that share a stamp half of the time (so some pairs form and are acted on)."""
    state = {}

    def make_color(rng):
        state["color"] = color(rng)
        return state["color"]

    def make_depth(rng):
        msg = depth(rng)
        if rng.random() < 0.5 and "color" in state:
            msg.header.stamp = state["color"].header.stamp
        return msg
    return make_color, make_depth


_policy_color, _policy_depth = _paired(_color_heightmap, lambda rng: fuzz_heightmap(rng, GRID.shape))

def _transforms(rng: np.random.Generator):
    """A TFMessage of one to three hostile transforms."""
    return TFMessage(transforms=[fuzz_transform(rng) for _ in range(int(rng.integers(1, 4)))])


# node -> (launcher name, parameters, node name for the barrier, [(topic, type, generator, latched)])
TARGETS = {
    "grasp_sim_node": ("grasp_sim_node", {"seed": 1, "camera_rate": 0.0}, names.SIM_NODE, [
        (names.GRASP_COMMAND, PoseStamped, fuzz_pose, False),
        (names.PUSH_COMMAND, PoseStamped, fuzz_pose, False),
    ]),
    # the camera pose from /tf and /tf_static (the default) ...
    "heightmap_node": ("heightmap_node", {}, "heightmap_node", [
        (names.COLOR_IMAGE, Image, fuzz_image, False),
        (names.DEPTH_IMAGE, Image, fuzz_image, False),
        (names.COLOR_CAMERA_INFO, CameraInfo, fuzz_camera_info, False),
        (names.TF, TFMessage, _transforms, False),
        (names.TF_STATIC, TFMessage, _transforms, True),
    ]),
    # ... and from the latched /camera/pose
    "heightmap_node_pose_topic": ("heightmap_node", {"camera_pose_source": "topic"}, "heightmap_node", [
        (names.COLOR_IMAGE, Image, fuzz_image, False),
        (names.DEPTH_IMAGE, Image, fuzz_image, False),
        (names.COLOR_CAMERA_INFO, CameraInfo, fuzz_camera_info, False),
        (names.CAMERA_POSE, PoseStamped, fuzz_pose, True),
    ]),
    "scripted_policy_heuristic": ("scripted_policy", {"mode": "heuristic"}, "scripted_policy", [
        (names.HEIGHTMAP_METADATA, MapMetaData, lambda rng: fuzz_metadata(rng, GOOD_METADATA), True),
        (names.HEIGHTMAP_DEPTH, Image, lambda rng: fuzz_heightmap(rng, GRID.shape), False),
        (names.OUTCOME, DiagnosticArray, fuzz_outcome, False),
    ]),
    "scripted_policy_colour": ("scripted_policy", {"mode": "colour"}, "scripted_policy", [
        (names.HEIGHTMAP_METADATA, MapMetaData, lambda rng: fuzz_metadata(rng, GOOD_METADATA), True),
        (names.SCENE, MarkerArray, fuzz_scene, True),
        (names.TARGET_SHAPE, String, lambda rng: String(data=fuzz_target(rng)), True),
        (names.OUTCOME, DiagnosticArray, fuzz_outcome, False),
    ]),
    "policy_node": ("policy_node", {"threads": 1, "learn_threads": 1, "checkpoint_every": 0}, "policy_node", [
        (names.HEIGHTMAP_METADATA, MapMetaData, lambda rng: fuzz_metadata(rng, GOOD_METADATA), True),
        (names.HEIGHTMAP_COLOR, Image, _policy_color, False),
        (names.HEIGHTMAP_DEPTH, Image, _policy_depth, False),
        (names.OUTCOME, DiagnosticArray, fuzz_outcome, False),
        (names.TARGET_SHAPE, String, lambda rng: String(data=fuzz_target(rng)), True),
    ]),
}


def _footprint(pid: int) -> dict:
    return {"rss_kb": rss_kb(pid), "fds": fd_count(pid)}


def fuzz_node(key: str, messages: int, domain: int, work_dir: Path, seed: int = 0) -> dict:
    """Start one node, send it `messages` malformed messages per subscription, and report what it took."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rcl_interfaces.srv import GetParameters

    from cell_contract.listeners import ListenerGate
    from cell_contract.qos import latched_qos, stream_qos

    launcher_name, params, node_name, subscriptions = TARGETS[key]
    if launcher_name == "policy_node":
        params = dict(params, run_dir=str(work_dir / "policy_run"))
    node = CellProcesses(domain, work_dir / "logs", {launcher_name: params}).start()
    process = node.processes[launcher_name]
    log_path = work_dir / "logs" / f"{launcher_name}.log"
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    probe = rclpy.create_node(f"fuzz_bench_{key}", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(probe)

    def spin_until(predicate, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            executor.spin_once(timeout_sec=0.02)
        return bool(predicate())

    result: dict = {"node": launcher_name, "parameters": params, "messages_per_subscription": messages,
                    "subscriptions": [topic for topic, *_ in subscriptions]}
    try:
        publishers = [(probe.create_publisher(kind, topic, latched_qos() if latched else stream_qos(20)), make)
                      for topic, kind, make, latched in subscriptions]
        gate = ListenerGate(probe)
        if not spin_until(lambda: all(gate.ready(pub) for pub, _ in publishers), 90):
            raise RuntimeError(f"{launcher_name} never subscribed to every topic")
        client = probe.create_client(GetParameters, f"/{node_name}/get_parameters")
        if not client.wait_for_service(timeout_sec=60):
            raise RuntimeError(f"{launcher_name} offers no parameter service")

        def barrier() -> bool:
            future = client.call_async(GetParameters.Request(names=["use_sim_time"]))
            return spin_until(future.done, 60)

        barrier()
        result["before"] = _footprint(process.pid)
        timeline = result["timeline"] = []  # {"round", "rss_kb", "fds"} every PROGRESS_EVERY rounds
        rng = np.random.default_rng(seed)
        start = time.monotonic()
        sent = 0
        for round_ in range(messages):
            for publisher, make in publishers:
                publisher.publish(make(rng))
                sent += 1
            if not barrier() or process.poll() is not None:
                break
            if (round_ + 1) % PROGRESS_EVERY == 0:
                timeline.append(dict(round=round_ + 1, **_footprint(process.pid)))
                print(f"fuzz {key}: {round_ + 1}/{messages} rounds, {time.monotonic() - start:.0f} s, "
                      f"RSS {timeline[-1]['rss_kb']} kB", file=sys.stderr, flush=True)
        spin_until(lambda: False, 1.0)
        alive = process.poll() is None and barrier()
        result.update({
            "messages_sent": sent, "wall_s": round(time.monotonic() - start, 1),
            "after": _footprint(process.pid) if alive else None,
            "crashes": 0 if alive else 1, "answering_after": alive,
        })
        if alive and result["before"]["rss_kb"] and result["after"]["rss_kb"]:
            result["rss_growth_kb"] = result["after"]["rss_kb"] - result["before"]["rss_kb"]
            result["fd_change"] = result["after"]["fds"] - result["before"]["fds"]
            # from a tenth of the way in: what the first messages allocate once (a policy's first decisions and
            # updates, image buffers of the largest size seen) is not a growth that goes on
            warm = next((t for t in timeline if t["round"] >= messages // 10 and t["rss_kb"]), None)
            if warm is not None:
                rss = [t["rss_kb"] for t in timeline if t["round"] >= warm["round"] and t["rss_kb"]]
                result["after_warm_up"] = {"from_round": warm["round"], "rss_kb_at_start": warm["rss_kb"],
                                           "rss_kb_min": min(rss), "rss_kb_max": max(rss),
                                           "rss_growth_kb": result["after"]["rss_kb"] - warm["rss_kb"]}
        text = log_path.read_text(errors="replace") if log_path.exists() else ""
        result["log_lines"] = {"warn": text.count("[WARN]"), "error": text.count("[ERROR]"),
                               "traceback": text.count("Traceback")}
    except Exception as error:  # one node's failure must not hide the others'
        result.update({"error": repr(error), "crashes": int(process.poll() is not None)})
    finally:
        executor.shutdown()
        probe.destroy_node()
        rclpy.shutdown(context=context)
        result["exit_code"] = node.stop(timeout=30).get(launcher_name)
    return result


def bench_figures(messages: int = DEFAULT_MESSAGES, only: list[str] | None = None) -> dict:
    """Every node of TARGETS (or those in `only`), one after the other, each on its own private domain."""
    domain = private_domain_id()
    os.environ.update(cell_environment(domain_id=domain))  # this process's participant joins the nodes' domain
    unknown = sorted(set(only or ()) - set(TARGETS))
    if unknown:
        raise ValueError(f"unknown fuzz targets {unknown}; known: {sorted(TARGETS)}")
    report: dict = {"messages_per_subscription": messages, "nodes": {}}
    with tempfile.TemporaryDirectory(prefix="grasp_cell_fuzz_") as work:
        for key in TARGETS:
            if only and key not in only:
                continue
            report["nodes"][key] = fuzz_node(key, messages, domain, Path(work) / key)
    report["crashes"] = sum(int(r.get("crashes", 0)) for r in report["nodes"].values())
    return report
