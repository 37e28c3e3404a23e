"""The policy as a service, free of ROS: a request's state checked, its actions ranked, and what an executor
reports about a served candidate turned into a step the learner learns like any other.

Ranking (`rank`): one forward pass over the state (both primitives, every rotation, as a decision), the
invalid cells masked as a decision masks them (`valid_masks`), then the primitives the request does not
allow and the actions that failed on the unchanged scene (the avoid list of the cell, `avoid_radius_cells`
around each); the best action first, then each next best that lies more than `avoid_radius_cells` from every
candidate of its primitive already taken, so the candidates are distinct actions, not neighbouring pixels of one.
A learning policy explores on its first candidate as a decision does (epsilon-random with probability epsilon;
`explored` says so); a frozen one ranks greedily.

Learning from served candidates (`ServedLearning`, a node that does not drive its cell itself): every ranked
state is kept with its candidates (the last SERVED_STATES of them); an outcome names its command's pose and,
in its typed form, the stamp of the state the command was chosen on; the candidate it matches becomes the cell's
command in flight, and from there the loop's own rules apply (policy_node.loop: the reward, the avoid list, s' =
the first state stamped at or after the outcome, a rejection learnt with s' = s, "busy" not learnt).

`OutcomeFilter`: the sim publishes each outcome twice, as a diagnostic_msgs/DiagnosticArray and as a typed
grasp_cell_interfaces/ActionOutcome; a node that reads both takes the first copy and drops the second.
"""

from __future__ import annotations

import hashlib
import math
import time
from collections import OrderedDict
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from cell_contract.grid import HeightmapGrid
from cell_contract.names import PRIMITIVES
from cell_contract.outcome import Outcome
from cell_contract.shapes import SHAPES

from .acting import Decision, _use_threads, valid_masks
from .actions import action_pose
from .loop import POSE_TOLERANCE_M, WAIT_NEXT_STATE, WAIT_OUTCOME, WAIT_STATE, CellLoop, OnlineLoop, Pending, Step
from .state import Observation

MAX_TOP_K = 32  # candidates one request may ask for (each one more arg-max over the Q maps)
MAX_GRID_CELLS = 1024 * 1024  # a sent heightmap's cells at most: bounds the forward pass a request can ask for
SERVED_STATES = 16  # ranked states kept for the outcomes that may follow (a few per executed action)
OUTCOMES_REMEMBERED = 64  # outcome keys the filter keeps


class RequestError(ValueError):
    """A request the service cannot answer; the message says why and goes back in the response."""


@dataclass(frozen=True)
class Candidate:
    """One ranked action: the decision it would be and its world pose (x, y, z, yaw)."""

    decision: Decision
    pose: tuple[float, float, float, float]


@dataclass(frozen=True)
class Ranking:
    state: Observation  # the state ranked (its target mask included)
    candidates: tuple[Candidate, ...]
    decision_ms: float


def allowed_primitives(names) -> tuple[str, ...]:
    """The request's primitives (empty = all), in PRIMITIVES order; RequestError on an unknown one."""
    names = [str(name) for name in names]
    unknown = sorted({name for name in names if name not in PRIMITIVES})
    if unknown:
        raise RequestError(f"unknown primitive(s) {unknown}: expected some of {list(PRIMITIVES)}")
    return tuple(p for p in PRIMITIVES if not names or p in names)


def check_top_k(top_k: int) -> int:
    top_k = int(top_k) or 1
    if top_k > MAX_TOP_K:
        raise RequestError(f"top_k {top_k} is more than {MAX_TOP_K}")
    return top_k


def check_target(target: str, use_mask: bool, identifier_loaded: bool) -> str:
    """The request's target shape ('' = the target in force); RequestError when it names no shape or the network
    cannot be told one."""
    if not target:
        return ""
    if target not in SHAPES:
        shown = target if len(target) <= 40 else f"{target[:40]}... ({len(target)} characters)"
        raise RequestError(f"unknown target_shape {shown!r}: expected one of {list(SHAPES)}")
    if not use_mask:
        raise RequestError(f"target_shape {target!r}: this network has no target mask channel (it was started "
                           "without an identifier), so it cannot be conditioned on a target")
    if not identifier_loaded:
        raise RequestError(f"target_shape {target!r}: no shape identifier is loaded to mask the target")
    return target


def check_grid(grid: HeightmapGrid, shape: tuple[int, int]) -> None:
    """The sent heightmaps against the grid they claim."""
    if grid.shape != shape:
        raise RequestError(f"metadata describes a {grid.height}x{grid.width} grid but the heightmaps are "
                           f"{shape[0]}x{shape[1]}")
    if shape[0] * shape[1] > MAX_GRID_CELLS or min(shape) < 1:
        raise RequestError(f"heightmaps of {shape[0]}x{shape[1]} cells: expected 1 to {MAX_GRID_CELLS} cells")


def check_depth(depth: np.ndarray) -> None:
    """NaN is an empty cell (the contract's); an infinite height is no measurement of anything."""
    if np.isinf(depth).any():
        raise RequestError(f"depth heightmap holds {int(np.isinf(depth).sum())} infinite heights (NaN marks an "
                           "empty cell; nothing else may be non-finite)")


def _suppress(allowed: torch.Tensor, primitive: int, row: int, col: int, radius: int) -> None:
    allowed[primitive, :, max(0, row - radius):row + radius + 1, max(0, col - radius):col + radius + 1] = False


def rank(agent, state: Observation, grid: HeightmapGrid, primitives: tuple[str, ...], top_k: int,
         avoid=()) -> Ranking:
    """The state's best `top_k` distinct actions of the allowed primitives (module docstring); fewer when fewer
    are valid, none when no allowed primitive may act anywhere."""
    chooser = agent.thread_chooser  # timed as a decision is: a ranking is one
    threads = chooser.choose() if chooser else agent.decide_threads
    _use_threads(threads)
    start = time.perf_counter()
    q = agent.q_maps(state)  # (2, R, H, W)
    if chooser:
        chooser.record(threads, (time.perf_counter() - start) * 1e3)
    masks = valid_masks(state.depth, agent.config)
    for index, name in enumerate(PRIMITIVES):
        if name not in primitives:
            masks[index] = False
    masked = agent._masked(q, masks, avoid)
    state_max = float(agent._masked(q, masks).max()) if masks.any() else -math.inf
    allowed = torch.isfinite(masked)
    radius = int(agent.config.avoid_radius_cells)
    rotations = q.shape[1]
    candidates = []
    epsilon = agent.current_epsilon()
    if masks.any() and not agent.eval_mode:
        agent.steps += 1  # a learning policy's choice counts as a decision (epsilon decays with them)
        if agent.rng.random() < epsilon:  # explore, as a decision would: a random valid action comes first
            acting = [k for k in range(2) if masks[k].any()]
            p = acting[int(agent.rng.integers(len(acting)))]
            rot = int(agent.rng.integers(rotations))
            cells = np.flatnonzero(masks[p])
            row, col = np.unravel_index(int(cells[agent.rng.integers(cells.size)]), masks[p].shape)
            candidates.append(_candidate(agent, q, grid, state, p, rot, int(row), int(col), state_max, True, epsilon))
            _suppress(allowed, p, int(row), int(col), radius)
    while len(candidates) < top_k and bool(allowed.any()):
        scores = masked.masked_fill(~allowed, -math.inf)
        p, rot, row, col = (int(i) for i in np.unravel_index(int(torch.argmax(scores)), scores.shape))
        candidates.append(_candidate(agent, q, grid, state, p, rot, row, col, state_max, False, epsilon))
        _suppress(allowed, p, row, col, radius)
    decision_ms = (time.perf_counter() - start) * 1e3
    for candidate in candidates:
        candidate.decision.decision_ms = decision_ms
    return Ranking(state, tuple(candidates), decision_ms)


def _candidate(agent, q, grid, state, p, rot, row, col, state_max, explored, epsilon) -> Candidate:
    decision = Decision(PRIMITIVES[p], rot, row, col, float(q[p, rot, row, col]), state_max, explored,
                        float(epsilon), 0.0)  # no Q maps kept: a served state is held a while
    pose = action_pose(grid, rot, row, col, state.depth, agent.config.num_rotations)
    return Candidate(decision, pose)


def model_label(source: Path | None) -> str:
    """The network's name in a response: its file and the first 16 hex digits of the file's SHA-256, or 'fresh'."""
    if source is None:
        return "fresh (randomly initialised)"
    path = Path(source)
    if path.is_dir():
        path = next((path / name for name in ("agent.pt", "policy.pt") if (path / name).is_file()), path)
    try:
        digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    except OSError:
        return str(path)
    return f"{path} sha256:{digest}"


def outcome_key(outcome: Outcome) -> tuple:
    return (outcome.stamp_ns, outcome.primitive, round(outcome.x, 4), round(outcome.y, 4), outcome.executed)


class OutcomeFilter:
    """The first copy of each outcome passes, its copy from the other topic does not. Two outcomes from one topic
    both pass, even alike (two rejections of one pose at one sim time: a rejection does not move the clock)."""

    def __init__(self, size: int = OUTCOMES_REMEMBERED) -> None:
        self.size = size
        self.seen: OrderedDict[tuple, str] = OrderedDict()  # outcome key -> the topic that brought it

    def first_time(self, outcome: Outcome, topic: str) -> bool:
        key = outcome_key(outcome)
        if self.seen.get(key, topic) != topic:
            del self.seen[key]  # the pair is complete
            return False
        self.seen[key] = topic
        self.seen.move_to_end(key)
        while len(self.seen) > self.size:
            self.seen.popitem(last=False)
        return True


class ServedStates:
    """The last SERVED_STATES ranked states and their candidates, by the state's stamp."""

    def __init__(self, size: int = SERVED_STATES) -> None:
        self.size = size
        self.rankings: OrderedDict[int, Ranking] = OrderedDict()

    def add(self, ranking: Ranking) -> None:
        stamp = ranking.state.stamp_ns
        if stamp in self.rankings:  # a state ranked again (another request): the newer candidates match first
            old = self.rankings.pop(stamp)
            ranking = replace(ranking, candidates=(ranking.candidates + old.candidates)[:4 * MAX_TOP_K])
        self.rankings[stamp] = ranking
        while len(self.rankings) > self.size:
            self.rankings.popitem(last=False)

    def match(self, outcome: Outcome, state_stamp_ns: int | None) -> Pending | None:
        """The served candidate an outcome reports on: the same primitive at the same x, y, ranked on the state
        of `state_stamp_ns` (None: on any state kept, the newest first)."""
        if state_stamp_ns is not None:
            rankings = [self.rankings[state_stamp_ns]] if state_stamp_ns in self.rankings else []
        else:
            rankings = list(reversed(self.rankings.values()))
        for ranking in rankings:
            for candidate in ranking.candidates:
                x, y, _, _ = candidate.pose
                if (candidate.decision.primitive == outcome.primitive
                        and math.isclose(outcome.x, x, abs_tol=POSE_TOLERANCE_M)
                        and math.isclose(outcome.y, y, abs_tol=POSE_TOLERANCE_M)):
                    return Pending(ranking.state, candidate.decision, candidate.pose, time.monotonic())
        return None


class ServedLearning:
    """A cell that an external executor drives: the outcomes of served candidates, completed into steps."""

    def __init__(self, loop: OnlineLoop, cell: CellLoop) -> None:
        self.loop, self.cell = loop, cell
        self.served = ServedStates()
        self.unmatched = 0  # outcomes of no served candidate (another executor's, or a state no longer kept)

    def on_state(self, obs: Observation, target: str = "") -> Step | None:
        """A new state: the latest one; s' of the outcome waiting for one."""
        cell = self.cell
        cell.latest = obs
        if cell.phase == WAIT_NEXT_STATE and obs.stamp_ns >= cell.outcome.stamp_ns:
            return self.loop.complete(cell, obs, target, act=False)
        return None

    def on_outcome(self, outcome: Outcome, state_stamp_ns: int | None,
                   target: str = "") -> tuple[list[Step], str | None]:
        """An outcome: (the steps it completes, a warning worth logging or None)."""
        cell, steps = self.cell, []
        pending = self.served.match(outcome, state_stamp_ns)
        if pending is None:
            self.unmatched += 1
            return [], (f"{outcome.primitive} outcome at ({outcome.x:.3f}, {outcome.y:.3f}) matches no served "
                        "candidate; not learnt")
        if cell.phase == WAIT_NEXT_STATE:  # the next action came before its s': the last one goes without
            steps.append(self.state_timeout(target))
        elif cell.phase != WAIT_STATE:
            cell.forget_command()
        cell.pending = pending
        cell.set_phase(WAIT_OUTCOME)
        step, warning = self.loop.on_outcome(cell, outcome, target, act=False)
        if step is not None:
            if step.next_pending is not None:  # never: a served cell decides nothing itself
                raise AssertionError("a served step decided on its own")
            steps.append(step)
        if cell.phase == WAIT_OUTCOME:  # busy: forgotten by the loop already; anything else would hang
            cell.forget_command()
        return steps, warning

    def state_timeout(self, target: str = "") -> Step | None:
        """No s' came in time: complete without it (and decide nothing)."""
        cell = self.cell
        if cell.phase != WAIT_NEXT_STATE:
            return None
        cell.counts["lost_states"] += 1
        return self.loop.complete(cell, None, target, act=False)
