"""policy_node's targeted mode: which target is in force and the identifier that masks it.

The rules are in shape_identifier (effective_target, TargetConditioner); this keeps the node's state
(the sim's target, the loaded identifier) and logs what the observations are conditioned on, once per
change. It reads parameters and logs through the node it is given, and builds no messages.
"""

from __future__ import annotations

from cell_contract.shapes import SHAPES

from .shape_identifier import IdentifierError, ShapeIdentifier, TargetConditioner, effective_target, load_identifier
from .state import Observation

# The identifier runs on one torch thread: beside a busy sim on a small machine two threads stall at
# OpenMP barriers (about 10 ms per 224 x 224 mask on one thread, 88 ms measured on two). The decision
# keeps its own thread setting.
IDENTIFIER_THREADS = 1


class Conditioning:
    """The target in force (the sim's when it names one) and the target-mask conditioner."""

    def __init__(self, node, use_mask: bool) -> None:
        self.node = node
        self.logger = node.get_logger()
        self.conditioner = TargetConditioner(use_mask, self._load(node.get_parameter("identifier").value))
        self.sim_target = ""  # the sim's target in force ('' = untargeted or none known yet)
        self.sim_target_topic = False  # the sim publishes it on /grasp_cell/target_shape (else: from outcomes)
        self._targets_by_cell: dict[str, str] = {}  # a fleet's cells: the last target each one named
        self._described = None  # (target, identifier path, identifier loaded) last logged

    def _own(self, name: str) -> str:
        return str(self.node.get_parameter(name).value)

    def target(self) -> str:
        """The target the reward and the mask follow (see effective_target)."""
        return effective_target(self._own("target_shape"), self.sim_target)

    def _load(self, path: str) -> ShapeIdentifier | None:
        if not path:
            return None
        try:
            identifier = load_identifier(path, threads=IDENTIFIER_THREADS)
        except IdentifierError as error:
            self.logger.error(f"identifier unusable, the target mask channel stays all zeros: {error}")
            return None
        accuracy = identifier.metadata.get("heldout_blob_accuracy")
        self.logger.info(f"identifier loaded from {path} (held-out blob accuracy {accuracy})")
        return identifier

    def swap_identifier(self, path: str) -> str | None:
        """Load another identifier at runtime; the reason it cannot be, or None."""
        if not self.conditioner.use_mask:
            return ("the policy started without an identifier, so its network has no mask channel; "
                    "restart it with identifier:=FILE")
        if not path:
            self.conditioner.identifier = None
            return None
        try:
            self.conditioner.identifier = load_identifier(path, threads=IDENTIFIER_THREADS)
        except IdentifierError as error:
            return str(error)
        return None

    def describe(self) -> None:
        """Log what the observations are conditioned on, once per change of target or identifier."""
        target, path = self.target(), self._own("identifier")
        state = (target, path, self.conditioner.identifier is not None)
        if self._described == state:
            return
        self._described = state
        level, message = self.conditioner.describe(target, path)
        if level == "warn":  # rclpy refuses two severities from one call site, so two calls
            self.logger.warn(message)
        else:
            self.logger.info(message)

    def condition(self, observation: Observation) -> Observation:
        observation, problem = self.conditioner.condition(observation, self.target())
        if problem:
            self.logger.warn(problem, throttle_duration_sec=5.0)
        return observation

    def relabel(self, observation: Observation, shape: str) -> Observation | None:
        """The observation conditioned on `shape` (the loop's hindsight relabelling)."""
        return self.conditioner.relabel(observation, shape)

    def on_target_topic(self, msg, cell: str = "") -> None:
        self.sim_target_topic = True
        if not self._note_sim_target(msg.data):
            return
        self._targets_by_cell[cell] = msg.data
        named = sorted({target for target in self._targets_by_cell.values() if target})
        if len(named) > 1:  # one target slot serves the whole fleet (the reward's and the mask's)
            self.logger.warn(f"the cells name different targets {named}: one target serves the fleet, the last one "
                             f"heard ({msg.data!r}); give every cell the same target_shape", throttle_duration_sec=30.0)

    def on_outcome_target(self, target: str) -> None:
        if not self.sim_target_topic:  # an outcome names its attempt's target, not the next scene's
            self._note_sim_target(target)

    def _note_sim_target(self, target: str) -> bool:
        """Take the sim's target; False (and a warning) when it names no shape, which changes nothing."""
        if target not in ("",) + SHAPES:
            shown = target if len(target) <= 40 else f"{target[:40]}... ({len(target)} characters)"
            self.logger.warn(f"the sim names an unknown target_shape {shown!r}; ignored", throttle_duration_sec=5.0)
            return False
        own = self._own("target_shape")
        if target and own and target != own:
            self.logger.warn(f"target_shape {own!r} differs from the sim's {target!r}: the sim's wins (reward and "
                             "mask)", throttle_duration_sec=30.0)
        if target != self.sim_target:
            self.sim_target = target
            self.describe()
        return True
