"""The outcome of a primitive, as published on /grasp_cell/outcome and /grasp_cell/action_outcome.

On /grasp_cell/outcome one diagnostic_msgs/DiagnosticStatus per executed (OK) or rejected (WARN) command;
`values` are KeyValue strings. On /grasp_cell/action_outcome the same as a typed
grasp_cell_interfaces/msg/ActionOutcome, which also carries the command as it was executed (its stamp names
the state it was chosen on). This module is pure Python; `to_status` / `from_status` and `to_action_outcome` /
`from_action_outcome` convert to and from the messages (imported lazily so ROS-free code can use the rest).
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


def to_action_outcome(outcome: Outcome, command_stamp_ns: int = 0, frame_id: str = "world"):
    """The typed outcome; `command_stamp_ns`: the executed command's stamp (the state it was chosen on)."""
    from grasp_cell_interfaces.msg import ActionOutcome

    from .geometry import yaw_to_quaternion
    from .sim_time import to_time_msg

    msg = ActionOutcome()
    msg.header.stamp, msg.header.frame_id = to_time_msg(outcome.stamp_ns * 1e-9), frame_id
    msg.primitive = outcome.primitive
    command = msg.command
    command.header.stamp, command.header.frame_id = to_time_msg(command_stamp_ns * 1e-9), frame_id
    command.pose.position.x, command.pose.position.y, command.pose.position.z = outcome.x, outcome.y, outcome.z
    if math.isfinite(outcome.yaw):
        o = command.pose.orientation
        o.x, o.y, o.z, o.w = yaw_to_quaternion(outcome.yaw)
    msg.executed, msg.message = outcome.executed, outcome.message or ("executed" if outcome.executed else "rejected")
    msg.success, msg.object_id, msg.object_shape = outcome.success, outcome.object_id, outcome.object_shape
    msg.lifted_shapes = [shape for shape in outcome.lifted_shapes.split(",") if shape]
    msg.double_lift = outcome.double_lift
    msg.target_shape, msg.target_hit = outcome.target_shape, outcome.target_hit
    msg.attempt = outcome.attempt
    msg.objects_remaining, msg.objects_removed = outcome.objects_remaining, outcome.objects_removed
    msg.scene_objects = outcome.scene_objects
    msg.scene_reset, msg.reset_reason = outcome.scene_reset, outcome.reset_reason
    return msg


def from_action_outcome(msg) -> tuple[Outcome, int]:
    """(the outcome, its command's stamp in ns) from a typed outcome; ValueError on one that names no primitive
    or no finite position."""
    from .geometry import quaternion_problem, quaternion_to_yaw
    from .sim_time import to_nanoseconds

    if msg.primitive not in ("grasp", "push"):
        raise ValueError(f"outcome primitive {msg.primitive!r} is neither grasp nor push")
    position, o = msg.command.pose.position, msg.command.pose.orientation
    if not all(math.isfinite(v) for v in (position.x, position.y, position.z)):
        raise ValueError(f"outcome command position ({position.x}, {position.y}, {position.z}) is not finite")
    quaternion = (o.x, o.y, o.z, o.w)
    yaw = math.nan if quaternion_problem(*quaternion) else quaternion_to_yaw(*quaternion)
    outcome = Outcome(
        primitive=msg.primitive, executed=bool(msg.executed), message=msg.message, attempt=int(msg.attempt),
        success=bool(msg.success), object_id=int(msg.object_id), object_shape=msg.object_shape,
        target_shape=msg.target_shape, target_hit=bool(msg.target_hit), objects_remaining=int(msg.objects_remaining),
        scene_reset=bool(msg.scene_reset), x=float(position.x), y=float(position.y), z=float(position.z), yaw=yaw,
        lifted_shapes=",".join(msg.lifted_shapes), double_lift=bool(msg.double_lift),
        objects_removed=int(msg.objects_removed), scene_objects=int(msg.scene_objects), reset_reason=msg.reset_reason,
        stamp_ns=to_nanoseconds(msg.header.stamp))
    return outcome, to_nanoseconds(msg.command.header.stamp)
