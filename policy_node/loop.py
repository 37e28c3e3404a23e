"""The online learning loop of one cell, free of ROS.

state s -> decide -> command -> outcome -> s' (the first state stamped at or after the outcome) ->
reward -> avoid list -> decide on s' (the caller sends it at once, so the cell executes it while the
agent trains) -> learn from (s, a, r, s') with max Q(s') taken from that decision -> ...

Two objects, so that several cells can share one agent (and its replay memory):

- `CellLoop`: one cell's state (phase, the command in flight, the outcome waiting for s', the avoid
  list, the latest state, counters). Plain data; one per cell.
- `OnlineLoop`: the rules, bound to the shared agent; every method takes the cell it works on.

Learning is split from completing: `complete` returns a `Step` that carries the next command already
decided, and `learn(step)` does the update afterwards, so a caller can send the next command before
(or while) the agent learns. With learning in the loop (the env's `cell_dqn`), a rejected command is learnt
before the next decision (else the same greedy action would be chosen, and rejected, again); with a learner
thread the avoid list keeps it from recurring. `act` takes a decision made elsewhere, so
decisions for several waiting cells can come from one batched forward pass.

The avoid list holds the last AVOID_LIMIT failed actions, in the node and in the env's cell_dqn alike.

Hindsight relabelling (targeted mode, after Andrychowicz et al. 2017, Hindsight Experience Replay): a grasp
that lifted shape B while the target was A earns -1 for A, and it is also exactly what a policy told to
grasp B should have done. With a `relabel` callable (the state conditioned on another target: its target
mask remade for B) `learn` also stores that second experience, (s conditioned on B, a, +1, no future: the
episode of target B ends with the lift), in the replay memory. It costs no sim time, only one target mask.

Learning off the loop (`OnlineLoop(learn_in_loop=False)`, a node whose learner thread trains, policy_node.learner):
`complete` learns nothing, a rejected step included (the avoid list keeps the rejected action from recurring);
the caller hands every step to its learner.

Deferred decisions (`OnlineLoop(defer_decisions=True)`, a learner serving several cells): `act` only notes
the state the cell waits on (phase WAIT_DECISION); the caller decides for every waiting cell in one batched
forward pass and hands each decision back with `decided`. A step whose s' waits on such a decision is held
by the cell (`awaiting`) until then, so max Q(s') still comes from that decision; nothing is learnt inside
the loop (the caller's learner does it, a rejected step included: the avoid list keeps it from recurring).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from cell_contract.grid import HeightmapGrid
from cell_contract.outcome import Outcome, is_busy
from cell_contract.shapes import NOVEL_SHAPE, SHAPES

from .agent import Decision, DQNAgent, LearnStats, Transition
from .actions import action_pose
from .rewards import RewardConfig, RewardResult, change_detected, compute_reward
from .state import Observation

WAIT_STATE, WAIT_SIM, WAIT_OUTCOME, WAIT_NEXT_STATE, DONE = "wait_state", "wait_sim", "wait_outcome", "wait_next_state", "done"
WAIT_DECISION = "wait_decision"  # deferred: a state noted, its decision not yet made
# Failed actions remembered while the scene stays unchanged: enough to walk off a dead spot, bounded so a
# cell stuck on a scene that never changes does not mask ever more of the heightmap.
AVOID_LIMIT = 32
COUNTERS = ("attempts", "pushes", "rejected", "timeouts", "lost_states", "resets_requested")
POSE_TOLERANCE_M = 1e-4  # an outcome echoes its command's x, y


@dataclass
class Pending:
    """The command in flight: the state it was decided on, the decision and the pose (x, y, z, yaw)."""

    state: Observation
    decision: Decision
    pose: tuple[float, float, float, float]
    sent: float = 0.0  # monotonic wall time


@dataclass
class CellLoop:
    """One cell's place in the loop (everything here is per cell; the agent is shared)."""

    grid: HeightmapGrid
    max_attempts: int = 0  # stop acting after this many grasp attempts (0 = never)
    phase: str = WAIT_STATE
    since: float = field(default_factory=time.monotonic)  # when the phase began
    pending: Pending | None = None
    outcome: Outcome | None = None  # executed, waiting for s'
    avoid: list[tuple[int, int, int, int]] = field(default_factory=list)  # failed since the scene last changed
    latest: Observation | None = None
    counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(COUNTERS, 0))
    actions: int = 0  # transitions completed (grasps + pushes + rejections)
    # deferred decisions only
    wanted: Observation | None = None  # the state to decide on
    awaiting: Step | None = None  # the step whose max Q(s') is that decision's
    stranded: list = field(default_factory=list)  # held steps whose decision will never come: learn as they are

    def set_phase(self, phase: str) -> None:
        self.phase = phase
        self.since = time.monotonic()

    def waited(self) -> float:
        return time.monotonic() - self.since

    def finished(self) -> bool:
        return self.max_attempts > 0 and self.counts["attempts"] >= self.max_attempts

    def forget_command(self) -> None:
        """Drop the command in flight (and its outcome, and a deferred decision) and wait for a state."""
        self.pending, self.outcome, self.wanted = None, None, None
        if self.awaiting is not None:
            self.stranded.append(self.awaiting)
            self.awaiting = None
        self.set_phase(WAIT_STATE)


@dataclass
class Step:
    """One completed action, and the update still to make from it."""

    pending: Pending
    outcome: Outcome
    result: RewardResult
    target: str  # the target in force ('' = untargeted)
    target_hit: bool
    next_state: Observation | None  # s' as learnt from (None: lost)
    next_pending: Pending | None  # the next command, already decided (None: none yet)
    action: int  # the cell's transition count, this one included
    attempt: int  # the cell's grasp attempts so far
    stats: LearnStats | None = None
    learnt: bool = False
    reuse: Decision | None = None  # the decision on s' whose max_q is max Q(s')
    counts: dict = field(default_factory=dict)  # the cell's counters once this step was completed

    @property
    def counts_as_attempt(self) -> bool:
        return self.outcome.executed and self.pending.decision.primitive == "grasp"

    @property
    def succeeded(self) -> bool:
        """Success as the metrics count it: the target lifted (targeted), any lift (untargeted)."""
        return self.target_hit if self.target else self.outcome.success


def judge_target_hit(outcome: Outcome, target: str) -> bool:
    """The sim judges target_hit when it knows the target; else compare the lifted object's shape."""
    return outcome.target_hit if outcome.target_shape else (bool(target) and outcome.object_shape == target)


# (state, shape) -> the state conditioned on `shape` as the target, or None when that cannot be made
Relabel = Callable[[Observation, str], "Observation | None"]


def hindsight_transition(step: Step, relabel: Relabel | None,
                         reward_config: RewardConfig = RewardConfig()) -> Transition | None:
    """The relabelled experience of a targeted grasp that lifted another known shape: its state
    conditioned on the lifted shape, the same action, the target reward, no future term. None for any
    other step (untargeted, a miss, a push, a hit, a novel or unnamed object) or when no state can be made."""
    outcome, decision = step.outcome, step.pending.decision
    lifted = outcome.object_shape
    if (relabel is None or not step.target or decision.primitive != "grasp" or not outcome.executed
            or not outcome.success or step.target_hit or lifted == step.target
            or lifted not in SHAPES or lifted == NOVEL_SHAPE):
        return None
    state = relabel(step.pending.state, lifted)
    if state is None:
        return None
    return Transition(state, decision, reward_config.target_reward, False, None, 0.0, outcome.scene_reset)


class OnlineLoop:
    """The online loop's rules over one agent; every method works on the `CellLoop` it is given."""

    def __init__(self, agent: DQNAgent, avoid_repeats: bool = True, reward_config: RewardConfig = RewardConfig(),
                 defer_decisions: bool = False, relabel: Relabel | None = None,
                 log: Callable[[str], None] | None = None, learn_in_loop: bool = True) -> None:
        """`relabel`: turns on hindsight relabelling (module docstring); None: off. `log`: where the loop says
        what it leaves out (a learner thread calls it too). `learn_in_loop=False`: a learner thread learns
        every step, rejected ones too (module docstring); deferred decisions imply it."""
        self.agent = agent
        self.avoid_repeats = avoid_repeats
        self.reward_config = reward_config
        self.defer_decisions = defer_decisions
        self.learn_in_loop = learn_in_loop and not defer_decisions
        self.relabel = relabel
        self.log = log or (lambda text: None)
        self.hindsight_stored = 0  # relabelled experiences added to the replay memory
        # the state shape the replay memory takes since a grid change (None: whatever it is given first), and the
        # steps left out for being of another shape
        self.state_shape: tuple[int, int] | None = None
        self.old_grid_steps = 0

    # --- deciding ------------------------------------------------------------------------------
    def act(self, cell: CellLoop, obs: Observation, decision: Decision | None = None) -> Pending | None:
        """Decide on `obs` (unless the cell is finished); the caller sends the command, then calls `sent`."""
        if cell.finished():
            cell.set_phase(DONE)
            return None
        if decision is None and self.defer_decisions:
            cell.wanted = obs
            cell.set_phase(WAIT_DECISION)
            return None
        cell.wanted = None
        decision = decision or self.agent.decide(obs, avoid=cell.avoid)
        pose = action_pose(cell.grid, decision.rotation, decision.row, decision.col, obs.depth,
                           self.agent.config.num_rotations)
        cell.pending = Pending(obs, decision, pose)
        cell.set_phase(WAIT_SIM)
        return cell.pending

    def waiting(self, cells) -> list[CellLoop]:
        """The cells whose deferred decision is due."""
        return [cell for cell in cells if cell.phase == WAIT_DECISION and cell.wanted is not None]

    def decided(self, cell: CellLoop, decision: Decision) -> tuple[Pending | None, Step | None]:
        """A deferred decision on `cell.wanted`: (the command to send, the held step now ready to learn)."""
        obs, step = cell.wanted, cell.awaiting
        cell.awaiting = None
        pending = self.act(cell, obs, decision)
        if step is not None:
            step.reuse, step.next_pending = decision, pending
        return pending, step

    def sent(self, cell: CellLoop) -> None:
        cell.pending.sent = time.monotonic()
        cell.set_phase(WAIT_OUTCOME)

    def restart(self, cell: CellLoop, obs: Observation) -> Pending | None:
        """A new scene: forget the command in flight and the avoid list, act on `obs`."""
        cell.forget_command()
        cell.avoid.clear()
        return self.act(cell, obs)

    # --- inputs --------------------------------------------------------------------------------
    def on_state(self, cell: CellLoop, obs: Observation, target: str = "") -> Pending | Step | None:
        """A new state: act on it when waiting for one, complete the action when it is s'."""
        cell.latest = obs
        if cell.phase == WAIT_STATE:
            return self.act(cell, obs)
        if cell.phase == WAIT_NEXT_STATE and obs.stamp_ns >= cell.outcome.stamp_ns:
            return self.complete(cell, obs, target)
        return None

    def on_outcome(self, cell: CellLoop, outcome: Outcome, target: str = "",
                   act: bool = True) -> tuple[Step | None, str | None]:
        """An outcome: (the completed step or None, a warning worth logging or None). `act=False`: decide nothing
        on completing (a cell that an external executor drives)."""
        pending = cell.pending
        if cell.phase != WAIT_OUTCOME or pending is None:
            return None, f"unexpected {outcome.primitive} outcome while {cell.phase}; ignored"
        x, y, _, _ = pending.pose
        if outcome.primitive != pending.decision.primitive or not (
                math.isclose(outcome.x, x, abs_tol=POSE_TOLERANCE_M) and math.isclose(outcome.y, y, abs_tol=POSE_TOLERANCE_M)):
            return None, f"outcome for another command ({outcome.primitive} at ({outcome.x:.3f}, {outcome.y:.3f})); ignored"
        if outcome.stamp_ns < pending.state.stamp_ns:
            # an outcome from before the state this command was decided on: a restarted sim (its clock went back)
            # that ran the command on its own scene, or an older command's outcome that a hung sim sent late for
            # the same pose. Either way this outcome and the s' after it belong to another episode than s
            cell.counts["timeouts"] += 1
            cell.forget_command()
            return None, (f"{outcome.primitive} outcome stamped before the state it was decided on (a restarted "
                          "sim, or a late outcome of an older command): not learnt, acting on the next state")
        if not outcome.executed:
            cell.counts["rejected"] += 1
            warning = f"{outcome.primitive} rejected: {outcome.message}"
            if is_busy(outcome.message):  # not the action's fault: do not learn, act again shortly
                cell.forget_command()
                return None, warning
            cell.outcome = outcome
            return self.complete(cell, None, target, act), warning  # no new frame follows a rejection: s' = s
        cell.outcome = outcome
        cell.set_phase(WAIT_NEXT_STATE)
        if cell.latest is not None and cell.latest.stamp_ns >= outcome.stamp_ns:
            return self.complete(cell, cell.latest, target, act), None  # s' arrived before the outcome
        return None, None

    def conclude(self, cell: CellLoop, outcome: Outcome, next_obs: Observation, target: str = "",
                 act: bool = True) -> Step:
        """The outcome and s' together, from a cell that answers in step (e.g. the Gymnasium env): the
        same rules as on_outcome then on_state, without stamps (a rejected command's s' is s)."""
        cell.outcome = outcome
        if not outcome.executed:
            cell.counts["rejected"] += 1
        return self.complete(cell, next_obs if outcome.executed else None, target, act)

    def clock_went_back(self, cell: CellLoop, obs: Observation) -> bool:
        """A state older than the one the command in flight was decided on: the cell restarted (a new sim's
        clock starts again), so no outcome nor s' will come for that command."""
        return (cell.phase in (WAIT_SIM, WAIT_OUTCOME, WAIT_NEXT_STATE) and cell.pending is not None
                and obs.stamp_ns < cell.pending.state.stamp_ns)

    def outcome_timeout(self, cell: CellLoop) -> Pending | None:
        """No outcome came: forget the command; act on a restarted sim's first state if one came meanwhile (its
        clock began again: stamped before the command's state), else wait for the next state.

        A state stamped after the command's state may show the scene before the command ran (an idle frame
        shown before the command reached the sim): if the sim did run it and only its outcome was lost (a
        partition, a hung sim), a command decided on that state would run in a scene that has since changed."""
        cell.counts["timeouts"] += 1
        sent_on = cell.pending.state.stamp_ns if cell.pending else 0
        cell.forget_command()
        cell.avoid.clear()
        if cell.latest is not None and cell.latest.stamp_ns < sent_on:
            return self.act(cell, cell.latest)
        cell.latest = None
        return None

    def state_lost(self, cell: CellLoop, target: str = "") -> Step:
        """No s' came after the outcome: complete without it."""
        cell.counts["lost_states"] += 1
        return self.complete(cell, None, target)

    def new_grid(self, cell: CellLoop, grid: HeightmapGrid) -> str | None:
        """Switch the cell to another grid; the reason it cannot be, or None."""
        if grid.shape != cell.grid.shape:
            memory = self.agent.memory
            stored = memory.get([len(memory) - 1])[0].state.shape if len(memory) else None
            if stored is not None and stored != grid.shape:
                # states of another size cannot share minibatches with the stored ones
                return (f"a {grid.height}x{grid.width} grid does not fit the {stored[0]}x{stored[1]} states "
                        "in the replay memory")
            cell.latest = None
            # a command in flight or a deferred decision (a fleet's) was made on a state of the old grid: its
            # cells do not map onto the new one
            if (cell.pending is not None or cell.wanted is not None) and cell.phase != DONE:
                cell.forget_command()
            self.state_shape = grid.shape
        cell.grid = grid
        return None

    # --- completing and learning ---------------------------------------------------------------
    def complete(self, cell: CellLoop, next_obs: Observation | None, target: str = "", act: bool = True) -> Step:
        """Reward, avoid list and the next decision (on s', or on a newer state when s' was lost).

        `act=False`: decide nothing now (the caller acts on another state, e.g. a new episode's).
        The update is left to `learn(step)` unless the command was rejected.
        """
        pending, outcome = cell.pending, cell.outcome
        d = pending.decision
        if next_obs is not None:
            changed = change_detected(pending.state.depth, next_obs.depth, self.reward_config)
        else:
            changed = bool(outcome.executed and outcome.success)  # s' lost: the sim's own verdict
        target_hit = judge_target_hit(outcome, target)
        result = compute_reward(d.primitive, outcome.executed, outcome.success, changed, bool(target), target_hit,
                                outcome.scene_reset, self.reward_config)
        if outcome.executed:
            cell.counts["attempts" if d.primitive == "grasp" else "pushes"] += 1

        # failed actions on a scene that did not change are not repeated (see DQNAgent.decide, avoid)
        if result.changed or outcome.scene_reset or (next_obs is None and outcome.executed):
            cell.avoid.clear()
        elif result.reward <= 0 and self.avoid_repeats:
            cell.avoid = (cell.avoid + [(d.primitive_index, d.rotation, d.row, d.col)])[-AVOID_LIMIT:]
        # s' for learning: the new frame; a rejected command changed nothing (s' = s); a lost frame: none
        next_state = next_obs if next_obs is not None else (pending.state if not outcome.executed else None)
        acting_on = next_state
        if next_state is None:  # act on a frame of the scene after this action if one came, else wait for the next
            # one stamped before the outcome (an idle frame shown before the command reached the sim) shows the
            # scene before the action: a command decided on it would run in a scene that has since changed
            fresh = cell.latest is not None and cell.latest.stamp_ns >= max(outcome.stamp_ns, pending.state.stamp_ns + 1)
            acting_on = cell.latest if fresh else None
            cell.latest = acting_on
        cell.pending, cell.outcome = None, None
        cell.actions += 1
        step = Step(pending, outcome, result, target, target_hit, next_state, None, cell.actions,
                    cell.counts["attempts"], counts=dict(cell.counts))
        if not outcome.executed and self.learn_in_loop:
            self.learn(step)
        if cell.finished():
            cell.set_phase(DONE)
        elif acting_on is None or not act:
            cell.set_phase(WAIT_STATE)
        else:
            step.next_pending = self.act(cell, acting_on)
            if step.next_pending is None and cell.phase == WAIT_DECISION:
                if acting_on is next_state:
                    cell.awaiting = step
            elif acting_on is next_state:
                step.reuse = step.next_pending.decision
        return step

    def learn(self, step: Step, update: bool = True) -> LearnStats | None:
        """agent.learn on the step's (s, a, r, s') (once); max Q(s') from the decision on s' when there is one.

        `update=False`: store the experience without a gradient step (a learner below one update per step)."""
        if step.learnt:
            return step.stats
        step.learnt = True
        if self.agent.eval_mode:
            return None
        if self.state_shape is not None and step.pending.state.shape != self.state_shape:
            # completed on a grid its cell has since left (a fleet's step held for its s' decision or queued for
            # the learner): stored, it would share minibatches with the new grid's states, and every update
            # after it would fail; it is recorded, not learnt
            self.old_grid_steps += 1
            self.log(f"a step on the old {step.pending.state.shape[0]}x{step.pending.state.shape[1]} grid is "
                     f"recorded, not learnt ({self.old_grid_steps} so far)")
            return None
        next_value = 0.0
        if step.result.future and step.next_state is not None:
            next_value = step.reuse.max_q if step.reuse is not None else self.agent.max_q(step.next_state)
        pending = step.pending
        transition = Transition(pending.state, pending.decision, step.result.reward, step.result.future,
                                step.next_state, next_value, step.outcome.scene_reset)
        step.stats = self.agent.learn(transition) if update else self.agent.remember(transition)
        relabelled = hindsight_transition(step, self.relabel, self.reward_config)
        if relabelled is not None:
            self.agent.remember(relabelled, side=True)
            self.hindsight_stored += 1
        return step.stats
