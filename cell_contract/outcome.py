"""The outcome of a primitive, as published on /grasp_cell/outcome.

One diagnostic_msgs/DiagnosticStatus per executed (OK) or rejected (WARN) command;
`values` are KeyValue strings. This module is pure Python; `to_status` / `from_status`
convert to and from the message (imported lazily so ROS-free code can use the rest).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

OUTCOME_KEYS = (
    "attempt", "success", "object_id", "object_shape", "target_shape", "target_hit",
    "objects_remaining", "scene_reset", "x", "y", "z", "yaw",
)
# Keys added since: published and written always, read with their default when absent
# (bags and CSVs recorded before them stay readable).
OPTIONAL_OUTCOME_KEYS = ("lifted_shapes", "double_lift", "objects_removed", "scene_objects", "reset_reason")
ALL_OUTCOME_KEYS = OUTCOME_KEYS + OPTIONAL_OUTCOME_KEYS
# A command that came while a primitive ran is rejected with a message starting so: not the command's fault,
# and nothing about the object it aimed at; ask again once the primitive's outcome is out.
BUSY = "busy"
BUSY_MESSAGE = f"{BUSY}: a primitive is still executing"


def is_busy(message: str) -> bool:
    return message.startswith(BUSY)


# Why a scene was reset after an action (`reset_reason`; "" = it was not): nothing left, too many failed
# actions in a row, the action cap, no target left (targeted mode), the novelty switch.
RESET_REASONS = ("cleared", "failures", "action_cap", "targets_gone", "novelty")


@dataclass
class Outcome:
    primitive: str  # "grasp" or "push"
    executed: bool  # False = rejected (WARN), with `message` saying why
    message: str = ""
    attempt: int = 0  # grasp attempts executed so far (pushes do not count)
    # grasp: at the top of the lift an object was held between the finger pads, its lowest point above
    # the lift height; push: an object moved
    success: bool = False
    object_id: int = -1  # held (else lifted) object (grasp) or most-moved object (push), -1 = none
    object_shape: str = ""
    target_shape: str = ""  # "" = untargeted
    target_hit: bool = False  # the lifted object had the target shape
    objects_remaining: int = 0
    scene_reset: bool = False  # the scene was reset after this primitive
    x: float = math.nan
    y: float = math.nan
    z: float = math.nan
    yaw: float = math.nan
    lifted_shapes: str = ""  # grasp: every lifted object's shape, object_shape first, comma-separated
    double_lift: bool = False  # grasp: more than one object came up
    objects_removed: int = 0  # objects that left the scene through this action (lifted, or out of the workspace)
    scene_objects: int = 0  # objects the scene this action acted on started with (after settling)
    reset_reason: str = ""  # why the scene was reset after it: cleared, failures, action_cap, targets_gone, novelty
    stamp_ns: int = 0  # sim time when the scene settled

    def to_values(self) -> dict[str, str]:
        data = asdict(self)
        return {key: _format(data[key]) for key in ALL_OUTCOME_KEYS}


def _format(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


_TYPES = {f.name: f.type for f in fields(Outcome)}


def _parse(key: str, text: str):
    kind = _TYPES[key]
    if kind in ("bool", bool):
        if text not in ("true", "false"):
            raise ValueError(f"outcome value {key}={text!r} is not true/false")
        return text == "true"
    if kind in ("int", int):
        return int(text)
    if kind in ("float", float):
        return float(text)
    return text


def outcome_from_values(primitive: str, executed: bool, message: str, values: dict[str, str], stamp_ns: int = 0) -> Outcome:
    """Parse KeyValue strings; raise ValueError on missing or garbage values."""
    missing = [k for k in OUTCOME_KEYS if k not in values]
    if missing:
        raise ValueError(f"outcome lacks keys {missing}")
    parsed = {key: _parse(key, values[key]) for key in ALL_OUTCOME_KEYS if key in values}
    return Outcome(primitive=primitive, executed=executed, message=message, stamp_ns=stamp_ns, **parsed)


def to_status(outcome: Outcome):
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

    status = DiagnosticStatus()
    status.name = outcome.primitive
    status.hardware_id = "grasp_sim_node"
    status.level = DiagnosticStatus.OK if outcome.executed else DiagnosticStatus.WARN
    status.message = outcome.message or ("executed" if outcome.executed else "rejected")
    status.values = [KeyValue(key=k, value=v) for k, v in outcome.to_values().items()]
    return status


def from_status(status, stamp_ns: int = 0) -> Outcome:
    from diagnostic_msgs.msg import DiagnosticStatus

    if status.name not in ("grasp", "push"):
        raise ValueError(f"outcome name {status.name!r} is neither grasp nor push")
    values = {kv.key: kv.value for kv in status.values}
    executed = status.level == DiagnosticStatus.OK
    return outcome_from_values(status.name, executed, status.message, values, stamp_ns)
