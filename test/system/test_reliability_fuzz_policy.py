"""Malformed input never kills policy_node: >= 1000 fuzzed messages on each of its five subscriptions
(/heightmap/color, /heightmap/depth, /heightmap/metadata, /grasp_cell/outcome, /grasp_cell/target_shape) and, for
one cell, its sixth (the typed /grasp_cell/action_outcome), as one cell and as a fleet's learner (through its first
cell's namespace), then it still runs a normal step of
its loop: valid metadata + a valid 112 x 112 heightmap pair -> a command for that state;
a valid outcome + s' -> it learns (finite loss) and sends the next command.

This process plays an adversarial cell. Besides the random outcomes it answers some of the policy's
own commands with outcomes that match them (so they are acted on) but carry hostile values: stamps
far in the future or at 0, WARN rejections, absurd counters, NaN z/yaw, unknown target shapes. So the
decide -> learn -> decide path runs on hostile states (NaN/inf/negative/huge heights) too, not only the
validation in front of it.

Pacing: every round publishes one message per topic (the images are 112 x 112, 40-50 KB), then waits
until the node answered a parameter-service call made after them (`RosProbe.barrier`), so its readers
(depth 5 for images, 20 for outcomes, 1 for the latched metadata) are not overrun.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import MapMetaData
from sensor_msgs.msg import Image
from std_msgs.msg import String

from cell_contract import names
from cell_contract.grid import HeightmapGrid, Workspace
from cell_contract.images import numpy_to_image
from cell_contract.outcome import OUTCOME_KEYS, Outcome, to_status
from cell_contract.qos import stream_qos
from cell_contract.sim_time import to_nanoseconds, to_time_msg
from grasp_cell.bench.fuzz_messages import (fuzz_action_outcome, fuzz_image, fuzz_metadata, fuzz_outcome, fuzz_target,
                                           hostile_depth)
from grasp_cell_interfaces.msg import ActionOutcome
from node_process import node_process
from ros_probe import RosProbe

MESSAGES_PER_TOPIC = 1000
# A 112 x 112 grid at 4 mm (policy_node's resolution parameter): the policy decides and learns on ~200 hostile
# states, and a decision on this grid costs about a quarter of one on the default 224 x 224 grid.
GRID = HeightmapGrid(Workspace(), 0.004)
H, W = GRID.shape
POLICY_PARAMS = {"outcome_timeout": 0.5, "state_timeout": 0.5, "request_frame_after": 0.0, "checkpoint_every": 0,
                 "threads": 1, "learn_threads": 1, "seed": 5, "resolution": GRID.resolution}
REJECTION_WARNINGS = ("ignoring unusable /heightmap/metadata", "ignoring malformed outcome", "dropping heightmap pair",
                      "does not match the grid", "outcome for another command", "unexpected",
                      "names an unknown target_shape")


# --- generators --------------------------------------------------------------------------------------

def default_metadata() -> MapMetaData:
    ws = GRID.workspace
    msg = MapMetaData(resolution=GRID.resolution, width=W, height=H)
    msg.origin.position.x, msg.origin.position.y, msg.origin.position.z = ws.x_min, ws.y_min, ws.z_min
    msg.origin.orientation.w = 1.0
    return msg


def fuzz_stamp(rng: np.random.Generator, counter: int) -> Time:
    kind = rng.integers(10)
    if kind == 0:
        return Time(sec=2**31 - 1, nanosec=int(rng.choice([999_999_999, 2**32 - 1])))  # the end of time (+ overflow)
    if kind == 1:
        return Time(sec=int(rng.choice([-(2**31), -1, 0])), nanosec=int(rng.choice([0, 2**32 - 1])))
    if kind == 2:
        return Time(sec=int(rng.integers(0, 50)), nanosec=0)  # old stamps, repeated
    return Time(sec=1000 + counter, nanosec=int(rng.integers(0, 10**9)))


def fuzz_heightmap_pair(rng: np.random.Generator, stamp: Time) -> tuple[Image, Image]:
    color = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    color_msg = numpy_to_image(color, str(rng.choice(["rgb8", "bgr8"])), stamp, names.WORLD_FRAME)
    depth_msg = numpy_to_image(hostile_depth(rng, (H, W)), "32FC1", stamp, names.WORLD_FRAME)
    kind = int(rng.integers(9))
    if kind == 1:  # the wrong size, for one or both
        h, w = (int(v) for v in rng.choice([(H - 1, W), (H, W - 1), (1, 1), (2 * H, 2 * W), (H // 2, W // 2), (H, 1)]))
        color_msg = numpy_to_image(rng.integers(0, 256, (h, w, 3), dtype=np.uint8), "rgb8", stamp)
        if rng.random() < 0.5:
            depth_msg = numpy_to_image(np.zeros((h, w), np.float32), "32FC1", stamp)
    elif kind == 2:  # wrong or odd encodings
        color_msg.encoding = str(rng.choice(["32FC1", "mono8", "16UC1", "yuv422", "", "RGB8", "rgba8", "bgra8"]))
        depth_msg.encoding = str(rng.choice(["16UC1", "rgb8", "32FC1 ", "mono16", "32FC1"]))
    elif kind == 3:  # step / size mismatches, truncated data
        victim = color_msg if rng.random() < 0.5 else depth_msg
        victim.step = int(rng.choice([0, 1, victim.step - 1, victim.step + 1, 2**32 - 1]))
        if rng.random() < 0.5:
            victim.data = bytes(victim.data)[: int(rng.integers(0, len(victim.data)))]
    elif kind == 4:  # claimed big-endian: the same bytes read as other floats
        depth_msg.is_bigendian = 1
        color_msg.is_bigendian = int(rng.integers(0, 2))
    elif kind == 5:  # generic fuzzed images (huge claimed sizes, random bytes, ...)
        color_msg, depth_msg = fuzz_image(rng, (H, W)), fuzz_image(rng, (H, W))
        if rng.random() < 0.7:
            color_msg.header.stamp = depth_msg.header.stamp = stamp
    elif kind == 6:  # the two halves of a pair carry different stamps
        depth_msg.header.stamp = Time(sec=stamp.sec, nanosec=(stamp.nanosec + 1) % 10**9)
    elif kind == 7:  # padded rows (a valid step > width * 4) with hostile content
        padded = np.zeros((H, W + 3), np.float32)
        padded[:, :W] = hostile_depth(rng, (H, W))
        depth_msg.data, depth_msg.step = padded.tobytes(), (W + 3) * 4
    return color_msg, depth_msg


def hostile_outcome(rng: np.random.Generator, primitive: str, command: PoseStamped) -> DiagnosticArray:
    """An outcome that matches the command in flight (same primitive and x/y) with hostile values."""
    status = DiagnosticStatus(name=primitive, hardware_id="fuzzer")
    executed = rng.random() < 0.75
    status.level = DiagnosticStatus.OK if executed else DiagnosticStatus.WARN
    status.message = str(rng.choice(["executed", "busy: fuzzed", "rejected: fuzzed", "", "\u00ff" * 500]))
    garbage = {"attempt": ["-1", "0", "9" * 30], "object_id": ["-7", "99999999999"], "objects_remaining": ["-5", "0", "100000"],
               "object_shape": ["", "cube", "\u00ff" * 300, "x" * 10_000], "target_shape": ["", "", "cube", "\u2603"],
               "z": ["nan", "inf", "-inf", "1e308"], "yaw": ["nan", "inf", "-1e308", "3.14"]}
    values = {k: str(rng.choice(v)) for k, v in garbage.items()}
    for key in ("success", "target_hit", "scene_reset"):
        values[key] = str(rng.choice(["true", "false"]))
    values["x"], values["y"] = repr(command.pose.position.x), repr(command.pose.position.y)
    status.values = [KeyValue(key=k, value=values[k]) for k in OUTCOME_KEYS]
    msg = DiagnosticArray(status=[status])
    stamp_ns = to_nanoseconds(command.header.stamp)
    msg.header.stamp = [Time(sec=2**31 - 1, nanosec=999_999_999), Time(sec=0, nanosec=0),
                        to_time_msg(stamp_ns * 1e-9 + 0.5) if abs(stamp_ns) < 10**18 else Time()][int(rng.integers(3))]
    return msg


def scene(shift: int) -> tuple[np.ndarray, np.ndarray]:
    color = np.full((H, W, 3), (120, 110, 100), np.uint8)
    depth = np.full((H, W), np.nan, np.float32)  # empty cells are NaN, as heightmap_node publishes them
    r0, c0 = 45 + shift // 2, 50 - shift // 2
    color[r0:r0 + 10, c0:c0 + 10] = (200, 40, 40)
    depth[r0:r0 + 10, c0:c0 + 10] = 0.04
    return color, depth


# --- the test ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("cells", ["", "cell_0,cell_1"], ids=["one cell", "fleet"])
def test_thousand_fuzzed_messages_per_subscription_then_a_normal_step(tmp_path, cells):
    """A fleet's policy is fuzzed through its first cell's namespaced topics (its batched decisions, learner
    thread and per-cell ports on hostile states); the second cell stays silent, as a cell not started yet."""
    log = tmp_path / "policy_node.log"
    params = dict(POLICY_PARAMS, run_dir=str(tmp_path / "run"), **({"cells": cells} if cells else {}))
    namespace = "/" + cells.split(",")[0] if cells else ""

    def topic(name: str) -> str:
        return names.absolute(name, namespace) if namespace else name

    with node_process("policy_node.node", params=params, log_path=log) as process:
        # a fleet sends a cell's commands only once that cell's sim listens: the fuzzer plays the sim by name
        probe = RosProbe(names.SIM_NODE if cells else "policy_fuzzer")
        try:
            commands: list[tuple[str, PoseStamped]] = []
            for command_topic, primitive in ((topic(names.GRASP_COMMAND), "grasp"), (topic(names.PUSH_COMMAND), "push")):
                probe.node.create_subscription(PoseStamped, command_topic, lambda m, p=primitive: commands.append((p, m)),
                                               stream_qos(1000))
            probe.subscribe(topic(names.POLICY_METRICS), DiagnosticArray, depth=200)
            color_pub = probe.publisher(topic(names.HEIGHTMAP_COLOR), Image)
            depth_pub = probe.publisher(topic(names.HEIGHTMAP_DEPTH), Image)
            meta_pub = probe.publisher(topic(names.HEIGHTMAP_METADATA), MapMetaData, latched=True)
            outcome_pub = probe.publisher(topic(names.OUTCOME), DiagnosticArray)
            target_pub = probe.publisher(topic(names.TARGET_SHAPE), String, latched=True)
            publishers = (color_pub, depth_pub, meta_pub, outcome_pub, target_pub)
            typed_pub = None if cells else probe.publisher(names.ACTION_OUTCOME, ActionOutcome)  # not in a fleet
            if typed_pub is not None:
                publishers += (typed_pub,)
            for pub in publishers:
                assert probe.wait_for_subscribers(pub, 60), f"policy_node never subscribed: {log.read_text()[-2000:]}"
            barrier = probe.barrier("policy_node", log=log)  # the node's executor is never stuck in a callback

            rng = np.random.default_rng(2024)
            sent = dict.fromkeys(("color", "depth", "metadata", "outcome", "target_shape")
                                 + (() if cells else ("action_outcome",)), 0)
            answered = 0
            for i in range(MESSAGES_PER_TOPIC):
                meta_pub.publish(fuzz_metadata(rng, default_metadata()))
                sent["metadata"] += 1
                color_msg, depth_msg = fuzz_heightmap_pair(rng, fuzz_stamp(rng, i))
                first, second = (color_pub, depth_pub) if rng.random() < 0.5 else (depth_pub, color_pub)
                first.publish(color_msg if first is color_pub else depth_msg)
                second.publish(depth_msg if second is depth_pub else color_msg)
                sent["color"] += 1
                sent["depth"] += 1
                outcome_pub.publish(fuzz_outcome(rng))
                sent["outcome"] += 1
                target_pub.publish(String(data=fuzz_target(rng)))
                sent["target_shape"] += 1
                if typed_pub is not None:
                    typed_pub.publish(fuzz_action_outcome(rng))
                    sent["action_outcome"] += 1
                if len(commands) > answered:  # the policy acted: answer its newest command with a hostile outcome
                    primitive, command = commands[-1]
                    answered = len(commands)
                    outcome_pub.publish(hostile_outcome(rng, primitive, command))
                barrier()
                if i % 100 == 0:
                    assert process.poll() is None, log.read_text()[-3000:]
            assert min(sent.values()) >= MESSAGES_PER_TOPIC
            assert process.poll() is None, log.read_text()[-3000:]
            text = log.read_text()
            assert "Traceback" not in text, text[-3000:]
            assert len(commands) >= 5, f"the policy acted on only {len(commands)} hostile states"

            # --- a normal step: the grid, a good state -> a command for it; outcome + s' -> learning -----
            meta_pub.publish(default_metadata())
            target_pub.publish(String(data=""))  # untargeted again
            barrier()
            probe.spin(1.5)  # any command in flight times out (0.5 s) and is forgotten
            learned_before = len(probe.messages[topic(names.POLICY_METRICS)])
            good_sec = 10_000_000
            command = None
            for attempt in range(3):
                stamp = Time(sec=good_sec + attempt, nanosec=0)
                color, depth = scene(0)
                color_pub.publish(numpy_to_image(color, "rgb8", stamp, names.WORLD_FRAME))
                depth_pub.publish(numpy_to_image(depth, "32FC1", stamp, names.WORLD_FRAME))
                wanted = to_nanoseconds(stamp)
                if probe.wait_for(lambda wanted=wanted: any(to_nanoseconds(c.header.stamp) == wanted for _, c in commands), 10):
                    command = next((p, c) for p, c in commands if to_nanoseconds(c.header.stamp) == to_nanoseconds(stamp))
                    break
            assert command is not None, f"no command for a valid state after the fuzz; {log.read_text()[-3000:]}"
            primitive, pose = command
            position, q = pose.pose.position, pose.pose.orientation
            assert pose.header.frame_id == names.WORLD_FRAME
            assert GRID.workspace.contains(position.x, position.y)
            assert GRID.workspace.z_min <= position.z <= GRID.workspace.z_min + 0.05
            assert math.isclose(q.x**2 + q.y**2 + q.z**2 + q.w**2, 1.0, abs_tol=1e-6) and q.x == q.y == 0.0

            outcome_sec = to_nanoseconds(pose.header.stamp) // 10**9 + 1
            outcome = Outcome(primitive, True, "executed", attempt=1, success=primitive == "grasp", object_id=0,
                              object_shape="cube", objects_remaining=3, x=position.x, y=position.y, z=position.z,
                              yaw=0.0, stamp_ns=outcome_sec * 10**9)
            array = DiagnosticArray(status=[to_status(outcome)])
            array.header.stamp = Time(sec=outcome_sec, nanosec=0)
            count = len(commands)
            outcome_pub.publish(array)
            next_stamp = Time(sec=outcome_sec, nanosec=1000)
            color, depth = scene(30)  # the scene changed
            color_pub.publish(numpy_to_image(color, "rgb8", next_stamp, names.WORLD_FRAME))
            depth_pub.publish(numpy_to_image(depth, "32FC1", next_stamp, names.WORLD_FRAME))
            assert probe.wait_for(lambda: any(to_nanoseconds(c.header.stamp) == to_nanoseconds(next_stamp)
                                              for _, c in commands[count:]), 15), "no command for s'"
            assert probe.wait_for(lambda: len(probe.messages[topic(names.POLICY_METRICS)]) > learned_before, 15)
            values = {kv.key: kv.value for kv in probe.messages[topic(names.POLICY_METRICS)][-1].status[0].values}
            assert math.isfinite(float(values["loss"])), values
            assert process.poll() is None

            text = log.read_text()
            # a fleet's learner thread survives a failing step by logging it: none may fail
            assert not re.search(r"learner: \w+(Error|Exception)", text), text[-3000:]
            rejections = sum(text.count(w) for w in REJECTION_WARNINGS)
            assert rejections > 0, "rejections are logged"
            # throttled: a flood of ~5000 bad messages must not become thousands of log lines
            assert rejections < 400, f"{rejections} rejection lines for {5 * MESSAGES_PER_TOPIC} messages: not throttled"
            print(f"fuzzed {sent} + {answered} hostile matching outcomes; {len(commands)} commands; "
                  f"{rejections} rejection lines; metrics: loss {values['loss']}")
        finally:
            probe.close()

