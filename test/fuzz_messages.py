"""Seeded generators of malformed and adversarial messages for every subscription type."""

from __future__ import annotations

import math

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import CameraInfo, Image

from cell_contract.outcome import OUTCOME_KEYS

NASTY_FLOATS = (math.nan, math.inf, -math.inf, 0.0, -0.0, 1e308, -1e308, 1e-320, 0.5, 0.3, -0.1, 5.0, 1e6)
ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8", "32FC1", "16UC1", "yuv422", "", "RGB8", "32FC3", "8UC3", "\x00")
FRAMES = ("world", "", "camera_color_optical_frame", "map", "x" * 300)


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
