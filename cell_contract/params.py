"""Declaring ROS parameters with descriptors (description, ranges) in one line each, and the workspace
parameters every node shares."""

from __future__ import annotations

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

from .grid import Workspace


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


WORKSPACE_BOUNDS = ("x_min", "x_max", "y_min", "y_max", "z_min", "z_max")  # Workspace fields
# One name per bound for every node, so one YAML (`/**:`) configures them all.
WORKSPACE_PARAMETERS = tuple(f"workspace_{bound}" for bound in WORKSPACE_BOUNDS)
WORKSPACE_LIMIT_M = 2.0


def declare_workspace(node, purpose: str, read_only: bool = True):
    """Declare workspace_{x,y,z}_{min,max} (metres in `world`, defaults = Workspace()); returns the Workspace."""
    default = Workspace()
    for bound, name in zip(WORKSPACE_BOUNDS, WORKSPACE_PARAMETERS):
        declare(node, name, getattr(default, bound), f"workspace {bound} in world, metres: {purpose}",
                -WORKSPACE_LIMIT_M, WORKSPACE_LIMIT_M, read_only=read_only)
    return workspace_from({name: node.get_parameter(name).value for name in WORKSPACE_PARAMETERS})


def workspace_from(values: dict):
    """The Workspace of workspace_* parameter values; ValueError when they make none."""
    return Workspace(**{bound: float(values[name]) for bound, name in zip(WORKSPACE_BOUNDS, WORKSPACE_PARAMETERS)})
