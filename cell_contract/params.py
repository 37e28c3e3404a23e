"""Declaring ROS parameters with descriptors (description, ranges) in one line each."""

from __future__ import annotations

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor


def declare(node, name: str, default, description: str, low=None, high=None, read_only: bool = False,
            choices: tuple[str, ...] | None = None):
    """Declare `name` on `node` with a descriptor; returns the (possibly overridden) value.

    `low`/`high` become an integer or floating-point range (inclusive) so `ros2 param set`
    rejects values outside it; `choices` is documented in additional_constraints and must be
    enforced by the node's on-set callback (see `check_choice`).
    """
    descriptor = ParameterDescriptor(description=description, read_only=read_only)
    if low is not None and high is not None:
        if isinstance(default, bool):
            raise TypeError("ranges do not apply to bool parameters")
        if isinstance(default, int):
            descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=0)]
        else:
            descriptor.floating_point_range = [FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)]
    if choices:
        descriptor.additional_constraints = "one of: " + ", ".join(choices)
    return node.declare_parameter(name, default, descriptor).value


def check_choice(name: str, value, choices) -> str | None:
    """Reason string when `value` is not among `choices`, else None."""
    if value not in choices:
        return f"{name} must be one of {', '.join(map(str, choices))}; got {value!r}"
    return None
