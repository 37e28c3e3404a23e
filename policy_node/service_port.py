"""The policy's service over DDS: grasp_cell_interfaces/srv/GetActionCandidates in, the ranked candidates out,
and the typed outcomes an executor publishes (msgs_doc/policy_node.md, "The service").

This module only translates messages; the checks, the ranking and the learning from served candidates are
policy_node.serving's. A request runs on the node's executor thread as one callback, one forward pass: rclpy
takes the ready subscriptions before the ready services, so a heightmap or an outcome of the node's own loop
waits at most one ranking; requests that come together wait in the service's queue (`service_queue_depth`)
and are answered in turn, each one with candidates or with the reason there are none.
"""

from __future__ import annotations

import traceback

import numpy as np
from grasp_cell_interfaces.msg import ActionCandidate, ActionOutcome
from grasp_cell_interfaces.srv import GetActionCandidates
from rclpy.qos import QoSProfile, ReliabilityPolicy

from cell_contract import names
from cell_contract.images import ImageFormatError, color_to_rgb, image_to_numpy
from cell_contract.messages import grid_from_metadata, pose_stamped
from cell_contract.qos import EVENT_QUEUE_DEPTH, stream_qos
from cell_contract.sim_time import to_nanoseconds, to_time_msg

from .serving import (
    MAX_GRID_CELLS, Ranking, RequestError, allowed_primitives, check_depth, check_grid, check_target, check_top_k,
    rank,
)
from .state import Observation, StateFormatError


def _empty(image) -> bool:
    return not image.width and not image.height and not len(image.data)


class ServicePort:
    """The service and the typed-outcome subscription of a node serving one cell (`port`)."""

    def __init__(self, node, port, model: str, queue_depth: int, on_ranked, on_outcome) -> None:
        """`on_ranked(ranking)`: every answered ranking (kept for the outcomes that may follow);
        `on_outcome(msg)`: every typed outcome."""
        self.node, self.port, self.model = node, port, model
        self.on_ranked = on_ranked
        self.answered = self.refused = 0
        qos = QoSProfile(depth=queue_depth, reliability=ReliabilityPolicy.RELIABLE)
        self.service = node.create_service(GetActionCandidates, names.GET_ACTION_CANDIDATES, self._serve,
                                           qos_profile=qos)
        # volatile, as the DiagnosticArray outcome is read: matches a latched publisher (the sim's) and a plain one
        node.create_subscription(ActionOutcome, names.ACTION_OUTCOME, on_outcome, stream_qos(EVENT_QUEUE_DEPTH))

    def _serve(self, request, response):
        try:
            ranking = self._rank(request)
        except (RequestError, ImageFormatError, StateFormatError) as error:
            return self._refuse(response, str(error))
        except Exception as error:  # a failure of this request must not stop the node serving the next
            self.node.get_logger().error(f"{names.GET_ACTION_CANDIDATES}: request failed:\n{traceback.format_exc()}")
            return self._refuse(response, f"internal error: {type(error).__name__}: {error}")
        self.on_ranked(ranking)
        self.answered += 1
        stamp = to_time_msg(ranking.state.stamp_ns * 1e-9)
        response.success = True
        response.message = "" if ranking.candidates else "no allowed primitive may act anywhere on this state"
        response.state_stamp = stamp
        response.model = self.model()
        response.decision_ms = float(ranking.decision_ms)
        rotations = self.node.agent.config.num_rotations
        for candidate in ranking.candidates:
            d = candidate.decision
            response.candidates.append(ActionCandidate(
                primitive=d.primitive, pose=pose_stamped(*candidate.pose, stamp=stamp), q_value=float(d.q_value),
                rotation=d.rotation, num_rotations=rotations, row=d.row, col=d.col, explored=d.explored))
        return response

    def _refuse(self, response, reason: str):
        self.refused += 1
        self.node.get_logger().warn(f"{names.GET_ACTION_CANDIDATES}: {reason}", throttle_duration_sec=5.0)
        response.success, response.message, response.model = False, reason, self.model()
        return response

    def _rank(self, request) -> Ranking:
        agent, conditioning = self.node.agent, self.node.conditioning
        primitives = allowed_primitives(request.primitives)
        top_k = check_top_k(request.top_k)
        conditioner = conditioning.conditioner
        target = check_target(request.target_shape, conditioner.use_mask, conditioner.identifier is not None)
        state, grid = self._state(request)
        latest = state is self.port.cell.latest
        if target or (conditioner.use_mask and not latest):  # the latest is conditioned on the target in force
            state, problem = conditioner.condition(state, target or conditioning.target())
            if problem and target:
                raise RequestError(f"target_shape {target!r}: {problem}")
        # the failed actions on the cell's unchanged scene are skipped on its latest state, as a decision skips them
        return rank(agent, state, grid, primitives, top_k, self.port.cell.avoid if latest else ())

    def _state(self, request):
        """(the state, its grid): the heightmaps sent, or the latest the node has."""
        grid = self.port.cell.grid
        metadata_given = bool(request.metadata.width or request.metadata.height)
        if _empty(request.color) and _empty(request.depth):
            if metadata_given:
                raise RequestError("metadata given without heightmaps: send both, or neither for the latest state")
            latest = self.port.cell.latest
            if latest is None:
                raise RequestError(f"no heightmap yet: nothing on {self.port.where(names.HEIGHTMAP_COLOR)} and "
                                   f"{self.port.where(names.HEIGHTMAP_DEPTH)} fits the grid; send heightmaps instead")
            return latest, grid
        if _empty(request.color) or _empty(request.depth):
            raise RequestError("send both a colour and a depth heightmap, or neither (the latest state)")
        for what, image in (("colour", request.color), ("depth", request.depth)):
            if image.width * image.height > MAX_GRID_CELLS:
                raise RequestError(f"{what} heightmap of {image.width}x{image.height} is more than {MAX_GRID_CELLS} "
                                   "cells")
        if request.color.header.stamp != request.depth.header.stamp:
            raise RequestError("colour and depth heightmaps carry different stamps: not one state")
        color = color_to_rgb(image_to_numpy(request.color), request.color.encoding)
        if request.depth.encoding != "32FC1":
            raise RequestError(f"depth heightmap encoding {request.depth.encoding!r}, expected 32FC1 (metres above "
                               "the workspace floor)")
        depth = image_to_numpy(request.depth)
        if color.shape[:2] != depth.shape:
            raise RequestError(f"colour heightmap {color.shape[0]}x{color.shape[1]} and depth heightmap "
                               f"{depth.shape[0]}x{depth.shape[1]} differ in size")
        if metadata_given:
            try:
                grid = grid_from_metadata(request.metadata, grid.workspace.z_max)
            except (ValueError, TypeError) as error:
                raise RequestError(f"unusable metadata: {error}") from None
        elif grid.shape != depth.shape:
            raise RequestError(f"heightmaps of {depth.shape[0]}x{depth.shape[1]} do not fit the policy's "
                               f"{grid.height}x{grid.width} grid; send their metadata")
        check_grid(grid, depth.shape)
        check_depth(depth)
        return Observation(np.ascontiguousarray(color), depth.copy(),
                           stamp_ns=to_nanoseconds(request.color.header.stamp)), grid
