"""The replay-tail study's protocol (schema 2): a YAML file fixed before any run, and the schedule it implies.

A protocol names the shift protocols (`novelty`, `conflict`), each a task before the shift and a task after
it (sim parameters, plus the policy parameters the task needs), the learners (replay strategies with one
shared set of learner settings), the floors and the oracle, the seeds and the frozen-probe schedule.

Every run is cut into training segments that end at the probe points; each segment is a fresh cell that
starts from the previous segment's checkpoint (replay memory, optimizer, exploration step and random
state included). Segment i of seed k runs the sim with seed `segment_seed(k, i)`, so seed k shows every
strategy, floor and the oracle the same scene sequence in every segment. Probes run the frozen policy on
fixed scene sequences (`probe_seeds`, never used for training) and do not count as training attempts.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path

import yaml

STRATEGIES = ("tail", "tail_prioritized", "prioritized", "uniform")
FLOORS = ("random", "heuristic")
ORACLE = "oracle"
TASKS = ("pre", "post")  # the task before the shift and the task after it
METRICS = ("success", "target_hit")  # the outcome column a protocol scores a grasp by
TRAINING_SEED_STRIDE = 1000  # training sim seeds are seed * stride + segment index
_TOP_KEYS = {"schema", "name", "attempts", "shift_after", "seeds", "strategies", "floors", "oracle", "probe_points",
             "probe_attempts", "recovery_final_points", "learner", "sim", "probe_sim", "probe_policy", "probe_seeds", "protocols",
             "notes"}
_PROTOCOL_KEYS = {"metric", "pre", "post", "policy", "skip", "notes"}


class ProtocolError(ValueError):
    """A study protocol that cannot be run as written."""


@dataclass(frozen=True)
class ShiftProtocol:
    name: str
    metric: str  # outcomes.csv column a grasp is scored by
    pre: dict  # sim parameters of the task before the shift
    post: dict  # ... and after it
    policy: dict = field(default_factory=dict)  # policy parameters the protocol needs (every agent, every task)
    skip: tuple[str, ...] = ()  # agents that do not run this protocol (say why in the YAML)

    def task(self, task: str) -> dict:
        return self.pre if task == "pre" else self.post


@dataclass(frozen=True)
class StudyProtocol:
    name: str
    attempts: int
    shift_after: int
    seeds: tuple[int, ...]
    strategies: tuple[str, ...]
    floors: tuple[str, ...]
    oracle: bool
    probe_points: tuple[int, ...]
    probe_attempts: int
    recovery_final_points: tuple[int, ...]
    learner: dict
    sim: dict
    probe_sim: dict
    probe_policy: dict  # policy parameters of every probe on top of the run's (e.g. grasp_only)
    probe_seeds: dict  # task -> sim seed of its fixed probe scenes
    protocols: dict  # name -> ShiftProtocol
    source: dict  # the YAML as loaded, for the record

    @property
    def agents(self) -> tuple[str, ...]:
        return self.strategies + self.floors + ((ORACLE,) if self.oracle else ())

    def segments(self, learner: bool = True) -> list[tuple[int, int, int]]:
        """(index, start, stop) of the training segments; floors and the oracle train nothing, so they
        run only the segments after the shift (the same scenes the learners see there)."""
        points = self.probe_points
        segments = [(i, points[i - 1], points[i]) for i in range(1, len(points))]
        return segments if learner else [s for s in segments if s[1] >= self.shift_after]

    def segment_task(self, start: int) -> str:
        return "pre" if start < self.shift_after else "post"

    def segment_seed(self, seed: int, index: int) -> int:
        return seed * TRAINING_SEED_STRIDE + index


def is_learner(agent: str) -> bool:
    return agent in STRATEGIES


def _ints(values, what: str) -> tuple[int, ...]:
    if not isinstance(values, (list, tuple)) or not all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        raise ProtocolError(f"{what} must be a list of integers, got {values!r}")
    return tuple(values)


def parse_protocol(data: dict) -> StudyProtocol:
    """A validated StudyProtocol from the YAML's mapping; ProtocolError says what is wrong."""
    if not isinstance(data, dict) or data.get("schema") != 2:
        raise ProtocolError("a study protocol is a mapping with schema: 2")
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise ProtocolError(f"unknown protocol keys {sorted(unknown)}")
    attempts, shift = data.get("attempts"), data.get("shift_after")
    if not isinstance(attempts, int) or not isinstance(shift, int) or not 0 < shift < attempts:
        raise ProtocolError(f"need integers 0 < shift_after < attempts, got {shift!r}, {attempts!r}")
    seeds = _ints(data.get("seeds"), "seeds")
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise ProtocolError(f"seeds must be distinct non-negative integers, got {seeds}")
    strategies = tuple(data.get("strategies") or ())
    floors = tuple(data.get("floors") or ())
    bad = [s for s in strategies if s not in STRATEGIES] + [f for f in floors if f not in FLOORS]
    if bad or len(set(strategies)) != len(strategies) or len(set(floors)) != len(floors):
        raise ProtocolError(f"strategies from {STRATEGIES}, floors from {FLOORS}, each once; got {bad or 'duplicates'}")
    points = _ints(data.get("probe_points"), "probe_points")
    if points[0] != 0 or points[-1] != attempts or list(points) != sorted(set(points)) or shift not in points:
        raise ProtocolError(f"probe_points must rise strictly from 0 to attempts and include shift_after, got {points}")
    probe_attempts = data.get("probe_attempts")
    if not isinstance(probe_attempts, int) or probe_attempts < 1:
        raise ProtocolError(f"probe_attempts must be a positive integer, got {probe_attempts!r}")
    final = _ints(data.get("recovery_final_points") or [attempts], "recovery_final_points")
    if any(p not in points or p <= shift for p in final):
        raise ProtocolError(f"recovery_final_points must be probe points after the shift, got {final}")
    probe_seeds = data.get("probe_seeds") or {}
    if set(probe_seeds) != set(TASKS) or not all(isinstance(v, int) for v in probe_seeds.values()):
        raise ProtocolError(f"probe_seeds must give an integer for each of {TASKS}, got {probe_seeds!r}")
    highest_training_seed = max(seeds) * TRAINING_SEED_STRIDE + len(points)
    if any(v <= highest_training_seed for v in probe_seeds.values()) or len(set(probe_seeds.values())) != 2:
        raise ProtocolError(f"probe seeds {probe_seeds} must be distinct and above every training sim seed "
                            f"(up to {highest_training_seed}): probe scenes are never trained on")
    if max(seeds) * TRAINING_SEED_STRIDE + len(points) >= 2**31:
        raise ProtocolError("seeds too large for the sim's seed range")
    protocols = {}
    for name, spec in (data.get("protocols") or {}).items():
        if not isinstance(spec, dict) or set(spec) - _PROTOCOL_KEYS or not {"metric", "pre", "post"} <= set(spec):
            raise ProtocolError(f"protocol {name!r} needs metric, pre, post (and optionally policy, notes), got {spec!r}")
        if spec["metric"] not in METRICS:
            raise ProtocolError(f"protocol {name!r}: metric must be one of {METRICS}")
        for task in TASKS:
            if not isinstance(spec[task], dict) or "seed" in spec[task]:
                raise ProtocolError(f"protocol {name!r}: {task} is a mapping of sim parameters without seed")
        skip = tuple(spec.get("skip") or ())
        if any(a not in STRATEGIES + FLOORS + (ORACLE,) for a in skip):
            raise ProtocolError(f"protocol {name!r}: skip names unknown agents {skip}")
        protocols[name] = ShiftProtocol(name, spec["metric"], dict(spec["pre"]), dict(spec["post"]),
                                        dict(spec.get("policy") or {}), skip)
    if not protocols:
        raise ProtocolError("a protocol needs at least one entry under protocols")
    for key in ("learner", "sim", "probe_sim", "probe_policy"):
        value = data.get(key) or {}
        if not isinstance(value, dict) or "seed" in value:
            raise ProtocolError(f"{key} must be a mapping of parameters (seeds come from the schedule)")
    return StudyProtocol(
        name=str(data.get("name") or "study"), attempts=attempts, shift_after=shift, seeds=seeds,
        strategies=strategies, floors=floors, oracle=bool(data.get("oracle", False)), probe_points=points,
        probe_attempts=probe_attempts, recovery_final_points=final, learner=dict(data.get("learner") or {}),
        sim=dict(data.get("sim") or {}), probe_sim=dict(data.get("probe_sim") or {}),
        probe_policy=dict(data.get("probe_policy") or {}),
        probe_seeds=dict(probe_seeds), protocols=protocols, source=copy.deepcopy(data))


def load_protocol(path: str | Path) -> StudyProtocol:
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as error:
        raise ProtocolError(f"cannot read {path}: {error}") from None
    return parse_protocol(data)


def subset(protocol: StudyProtocol, protocols=None, seeds=None, agents=None) -> StudyProtocol:
    """The same protocol restricted to some shift protocols, seeds or agents (to run or tabulate a part)."""
    def keep(values, wanted):
        return tuple(v for v in values if wanted is None or v in wanted)

    unknown = [p for p in (protocols or ()) if p not in protocol.protocols]
    unknown += [s for s in (seeds or ()) if s not in protocol.seeds]
    unknown += [a for a in (agents or ()) if a not in protocol.agents]
    if unknown:
        raise ProtocolError(f"not in the protocol: {unknown}")
    return StudyProtocol(**{
        **protocol.__dict__,
        "protocols": {k: v for k, v in protocol.protocols.items() if protocols is None or k in protocols},
        "seeds": keep(protocol.seeds, seeds), "strategies": keep(protocol.strategies, agents),
        "floors": keep(protocol.floors, agents), "oracle": protocol.oracle and (agents is None or ORACLE in agents),
    })
