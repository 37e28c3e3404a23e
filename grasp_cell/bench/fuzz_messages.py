"""Seeded generators of malformed and adversarial messages for every subscription type: the fuzz tests' and
`grasp_cell bench --fuzz`'s (grasp_cell/bench/fuzz.py)."""

from __future__ import annotations

import copy
import math

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TransformStamped
from nav_msgs.msg import MapMetaData
from builtin_interfaces.msg import Time
from sensor_msgs.msg import CameraInfo, Image
from visualization_msgs.msg import Marker, MarkerArray

from cell_contract import names
from cell_contract.images import numpy_to_image
from cell_contract.outcome import OUTCOME_KEYS
from cell_contract.shapes import SHAPES

NASTY_FLOATS = (math.nan, math.inf, -math.inf, 0.0, -0.0, 1e308, -1e308, 1e-320, 0.5, 0.3, -0.1, 5.0, 1e6)
ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8", "32FC1", "16UC1", "yuv422", "", "RGB8", "32FC3", "8UC3", "\x00")
FRAMES = ("world", "", "camera_color_optical_frame", "map", "x" * 300)
HOSTILE_HEIGHTS = (np.nan, np.inf, -np.inf, -1.0, -1e30, 1e30, 3.4e38, 1e-45, 0.0, 0.05, 7.0)


def _float(rng) -> float:
    if rng.random() < 0.6:
        return float(rng.choice(NASTY_FLOATS))
    return float(rng.normal(0.3, 1.0))


def fuzz_pose(rng: np.random.Generator) -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = str(rng.choice(FRAMES))
    p, q = msg.pose.position, msg.pose.orientation
    p.x, p.y, p.z = _float(rng), _float(rng), _float(rng)
    if rng.random() < 0.3:  # near-valid: inside the workspace, mangled orientation
        p.x, p.y, p.z = float(rng.uniform(0.3, 0.7)), float(rng.uniform(-0.2, 0.2)), float(rng.uniform(0, 0.05))
    q.x, q.y, q.z, q.w = _float(rng), _float(rng), _float(rng), _float(rng)
    return msg


def fuzz_transform(rng: np.random.Generator, protected=()) -> TransformStamped:
    """A transform for /tf or /tf_static: nasty values, stamps and frame names (empty, its own parent,
    loops among a few names). Only unusable ones name a frame in `protected`, so a test's good chain
    is attacked but never legitimately re-parented."""
    names = ("world", "", "map", "a", "b", "c", "x" * 300, "/world", "\x00")
    msg = TransformStamped()
    msg.header.stamp.sec = int(rng.choice([0, 1, 100, 2**31 - 1, -5, int(rng.integers(0, 1000))]))
    msg.header.stamp.nanosec = int(rng.integers(0, 10**9))
    t, r = msg.transform.translation, msg.transform.rotation
    if rng.random() < 0.5:  # a usable transform among stray frames
        msg.header.frame_id, msg.child_frame_id = str(rng.choice(names)), str(rng.choice(names[2:6]))
        t.x, t.y, t.z = (float(v) for v in rng.normal(0, 1, 3))
        q = rng.normal(size=4)
        r.x, r.y, r.z, r.w = (float(v) for v in q / np.linalg.norm(q))
    else:  # unusable values, on any frame
        msg.header.frame_id, msg.child_frame_id = str(rng.choice(names + tuple(protected))), str(rng.choice(names + tuple(protected)))
        t.x, t.y, t.z = _float(rng), _float(rng), _float(rng)
        r.x, r.y, r.z, r.w = _float(rng), _float(rng), _float(rng), float(rng.choice((math.nan, 0.0, 2.0, math.inf)))
    return msg


def fuzz_image(rng: np.random.Generator, good_size=(480, 640)) -> Image:
    msg = Image()
    msg.header.frame_id = str(rng.choice(FRAMES))
    msg.header.stamp.sec = int(rng.integers(0, 1000))
    kind = rng.integers(6)
    height, width = good_size
    if kind == 0:  # huge claimed dimensions, tiny data
        height, width = int(rng.integers(10_000, 2**31 - 1)), int(rng.integers(10_000, 2**31 - 1))
    elif kind == 1:  # zero or odd sizes
        height, width = int(rng.integers(0, 3)), int(rng.integers(0, 5000))
    msg.height, msg.width = height, width
    msg.encoding = str(rng.choice(ENCODINGS))
    msg.is_bigendian = int(rng.integers(0, 2))
    msg.step = int(rng.choice([0, width, width * 3, width * 4, int(rng.integers(0, 2**31 - 1))]))
    size = int(rng.choice([0, 1, 100, 1000, min(height * width * 4, 2_000_000) if height * width < 10**7 else 10]))
    data = rng.integers(0, 256, size, dtype=np.uint8)
    if msg.encoding == "32FC1" and size >= 4 and kind == 2:  # right shape, NaN/inf payload
        data = np.full(size // 4, rng.choice([np.nan, np.inf, -np.inf, -1.0]), dtype=np.float32).view(np.uint8)
    msg.data = data.tobytes()
    return msg


def fuzz_camera_info(rng: np.random.Generator) -> CameraInfo:
    msg = CameraInfo()
    msg.header.frame_id = str(rng.choice(FRAMES))
    msg.width, msg.height = int(rng.choice([0, 1, 640, 320, 99999])), int(rng.choice([0, 1, 480, 240, 99999]))
    msg.k = [_float(rng) for _ in range(9)] if rng.random() < 0.7 else [0.0] * 9
    msg.p = [_float(rng) for _ in range(12)] if rng.random() < 0.5 else [0.0] * 12
    return msg


def fuzz_outcome(rng: np.random.Generator) -> DiagnosticArray:
    msg = DiagnosticArray()
    for _ in range(int(rng.integers(0, 3))):
        status = DiagnosticStatus()
        status.name = str(rng.choice(["grasp", "push", "", "jump", "grasp\x00"]))
        status.level = bytes([int(rng.choice([0, 1, 2, 3, 255]))])
        keys = [k for k in OUTCOME_KEYS if rng.random() < 0.8]
        garbage = ["", "nan", "inf", "true", "false", "-1", "1e999", "ÿ", "9" * 40, "cube"]
        status.values = [KeyValue(key=k, value=str(rng.choice(garbage))) for k in keys]
        msg.status.append(status)
    msg.header.stamp.sec = int(rng.integers(0, 2**31 - 1))
    return msg


def fuzz_metadata(rng: np.random.Generator, good: MapMetaData) -> MapMetaData:
    """Half of them the real grid `good` (so right-sized heightmaps get acted on), half hostile grids."""
    msg = copy.deepcopy(good)
    if rng.random() < 0.5:
        return msg
    nasty = (math.nan, math.inf, -math.inf, 0.0, -0.0, -0.004, 1e-45, 1e-30, 1e38, 3.4e38, 0.002, 0.001)
    if rng.random() < 0.7:
        msg.resolution = float(rng.choice(nasty))
    if rng.random() < 0.5:
        msg.width = int(rng.choice([0, 1, 2**32 - 1, 2**31, good.width // 2, 4 * good.width, int(rng.integers(0, 2**32))]))
    if rng.random() < 0.5:
        msg.height = int(rng.choice([0, 1, 2**32 - 1, 2**31, good.height // 2, 4 * good.height,
                                     int(rng.integers(0, 2**32))]))
    p = msg.origin.position
    for axis in "xyz":
        if rng.random() < 0.4:
            setattr(p, axis, float(rng.choice([math.nan, math.inf, -math.inf, 1e308, -1e308, 5.0, -3.0, 0.0])))
    if rng.random() < 0.3:
        q = msg.origin.orientation
        q.x, q.y, q.z, q.w = (float(v) for v in rng.choice([math.nan, 0.0, 7.0, -1.0], 4))
    return msg


def fuzz_target(rng: np.random.Generator) -> str:
    """Mostly names no shape (garbage, case, whitespace, huge, non-ASCII); now and then a real one."""
    kind = rng.integers(6)
    if kind == 0:
        return str(rng.choice(("",) + SHAPES))
    if kind == 1:
        return str(rng.choice(SHAPES)).upper() + " " * int(rng.integers(0, 3))
    if kind == 2:
        return "x" * int(rng.integers(10_000, 100_000))
    if kind == 3:
        return "".join(chr(int(c)) for c in rng.integers(0x80, 0x2FFF, int(rng.integers(1, 40))))
    if kind == 4:
        return "cube,cylinder"
    return "".join(chr(int(c)) for c in rng.integers(33, 127, int(rng.integers(1, 30))))


def hostile_depth(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """A heightmap of `shape` with one box and patches (or all of it) of NaN / inf / negative / huge heights."""
    height, width = shape
    depth = np.full(shape, 1e-4, np.float32)
    depth[30:50, 30:50] = 0.04
    for _ in range(int(rng.integers(1, 4))):
        r, c = int(rng.integers(0, height)), int(rng.integers(0, width))
        depth[r:r + int(rng.integers(1, 60)), c:c + int(rng.integers(1, 60))] = rng.choice(HOSTILE_HEIGHTS)
    if rng.random() < 0.2:
        depth[:] = rng.choice(HOSTILE_HEIGHTS)  # all NaN, all inf, all negative, ...
    return depth


def fuzz_scene(rng: np.random.Generator) -> MarkerArray:
    """Scene markers as the sim latches them, mangled: odd actions, ids and stamps, NaN / inf / huge poses,
    zero-length or NaN quaternions, sizes that are zero, negative or NaN, colours out of range; some whole."""
    msg = MarkerArray()
    for _ in range(int(rng.integers(0, 12))):
        marker = Marker()
        marker.header.frame_id = str(rng.choice(FRAMES))
        marker.header.stamp.sec = int(rng.choice([0, 1, 500, 2**31 - 1, -1, -(2**31)]))
        marker.header.stamp.nanosec = int(rng.choice([0, 999_999_999, 2**32 - 1]))
        marker.ns = str(rng.choice(("",) + SHAPES + ("x" * 1000,)))
        marker.id = int(rng.choice([0, 1, -1, 2**31 - 1, -(2**31), int(rng.integers(0, 100))]))
        marker.action = int(rng.choice([Marker.ADD, Marker.ADD, Marker.ADD, Marker.DELETE, Marker.DELETEALL, 7]))
        p, q, size = marker.pose.position, marker.pose.orientation, marker.scale
        if rng.random() < 0.4:  # a box the cell could hold
            p.x, p.y, p.z = float(rng.uniform(0.3, 0.7)), float(rng.uniform(-0.2, 0.2)), float(rng.uniform(0, 0.05))
            q.w = 1.0
            size.x = size.y = size.z = float(rng.uniform(0.02, 0.06))
        else:
            p.x, p.y, p.z = _float(rng), _float(rng), _float(rng)
            q.x, q.y, q.z, q.w = (float(rng.choice([0.0, math.nan, math.inf, 1.0, 1e308, -0.5])) for _ in range(4))
            size.x, size.y, size.z = (float(rng.choice([0.0, -0.03, math.nan, math.inf, 1e308, 0.04])) for _ in range(3))
        marker.color.r, marker.color.g, marker.color.b, marker.color.a = (_float(rng) for _ in range(4))
        msg.markers.append(marker)
    return msg


def fuzz_heightmap(rng: np.random.Generator, shape: tuple[int, int]) -> Image:
    """Heightmaps that decode: the grid's `shape` with hostile heights, the wrong size, three channels; and
    generic fuzzed images."""
    stamp = Time(sec=int(rng.integers(0, 1000)))
    kind = int(rng.integers(4))
    height, width = shape
    if kind == 0:
        return fuzz_image(rng, shape)
    if kind == 1:
        return numpy_to_image(hostile_depth(rng, shape), "32FC1", stamp, names.WORLD_FRAME)
    if kind == 2:
        wrong = tuple(int(v) for v in rng.choice([(1, 1), (height, 1), (height // 2, width), (300, 300)]))
        return numpy_to_image(hostile_depth(rng, wrong), "32FC1", stamp, names.WORLD_FRAME)
    return numpy_to_image(rng.integers(0, 256, (height, width, 3), dtype=np.uint8), "rgb8", stamp, names.WORLD_FRAME)


def fuzz_action_outcome(rng: np.random.Generator):
    """A typed outcome (grasp_cell_interfaces/msg/ActionOutcome) with hostile primitives, poses, stamps and values."""
    from grasp_cell_interfaces.msg import ActionOutcome

    msg = ActionOutcome()
    msg.header.stamp.sec = int(rng.choice([0, -1, 2**31 - 1, int(rng.integers(0, 2**31 - 1))]))
    msg.header.stamp.nanosec = int(rng.choice([0, 999_999_999, 2**32 - 1]))
    msg.header.frame_id = str(rng.choice(FRAMES))
    msg.primitive = str(rng.choice(["grasp", "push", "", "jump", "grasp\x00", "\u00ff" * 200]))
    msg.command = fuzz_pose(rng)
    msg.command.header.stamp.sec = int(rng.choice([0, -(2**31), 2**31 - 1, 1000]))
    msg.executed, msg.success, msg.target_hit, msg.scene_reset, msg.double_lift = (bool(rng.random() < 0.5)
                                                                                   for _ in range(5))
    msg.message = str(rng.choice(["", "busy: fuzzed", "executed", "\u2603" * 1000]))
    msg.object_id = int(rng.choice([-1, 0, -(2**31), 2**31 - 1]))
    msg.object_shape = str(rng.choice(("",) + SHAPES + ("x" * 5000,)))
    msg.target_shape = str(rng.choice(("", "cube", "\u2603", "teapot")))
    msg.lifted_shapes = [str(rng.choice(SHAPES + ("", ",", "x" * 100))) for _ in range(int(rng.integers(0, 4)))]
    msg.attempt = int(rng.choice([0, 1, 2**32 - 1]))
    msg.objects_remaining, msg.objects_removed, msg.scene_objects = (int(rng.choice([-1, 0, 2**31 - 1]))
                                                                      for _ in range(3))
    msg.reset_reason = str(rng.choice(["", "cleared", "x" * 300]))
    return msg
