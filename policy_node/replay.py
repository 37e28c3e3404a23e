"""Replay memory of compressed heightmap experiences, persisted to disk, and the sampling strategies.

An experience is (s, a, r, s') with a = (primitive, rotation, row, col), the label it was trained
towards (the label history) and the latest prediction Q(s, a) (surprise = |prediction - label|, for
prioritized replay). States are stored once as PNG bytes (`state.encode_state`): the s' of one
experience is usually the s of the next, and is shared rather than stored twice.

Strategies (`make_sampler`), each a small class with `probabilities(memory)` (the distribution of one
draw over the memory's indices, oldest = 0) and `sample(memory, batch_size, rng)` (distinct indices):

- `none`              never replays;
- `uniform`           every experience equally likely;
- `prioritized`       VPG-style: experiences ranked by surprise, rank k of n (0 = least surprising) drawn
                      as floor(u n) with u ~ Power(priority_exponent) (pdf a u^(a-1)), so the
                      probability grows strictly with surprise (a = 2: linearly in rank);
- `tail`              uniform over the most recent `tail_length` experiences only;
- `tail_prioritized`  each draw comes from the tail with probability `tail_fraction`, else from
                      `prioritized` over the whole memory.

Files: `save(path)` writes one .npz (numpy arrays only, no pickle) to a temporary file and renames it
over `path` (os.replace), so a crash leaves the old or the new file, never half of one. `load`
reads it with allow_pickle=False, so a file can never execute code; a malformed one raises
ReplayFormatError.
"""

from __future__ import annotations

import json
import os
from abc import ABC, abstractmethod
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from cell_contract.files import atomic_write

from .state import MAX_STATE_BYTES, EncodedState, Observation, decode_state, encode_state

FORMAT = "grasp_cell.replay/1"
DECODE_CACHE_STATES = 96  # decoded states kept (the tail's 64 experiences share about 65 states)
REPLAY_STRATEGIES = ("none", "uniform", "prioritized", "tail", "tail_prioritized")


class ReplayFormatError(ValueError):
    """A replay file is missing, truncated, foreign or inconsistent."""


@dataclass
class Sample:
    """One replayed experience, decoded."""

    index: int  # logical index in the memory (0 = oldest)
    state: Observation
    next_state: Observation | None
    primitive: int
    rotation: int
    row: int
    col: int
    reward: float
    label: float
    next_value: float
    future: bool
    predicted: float


# column name -> dtype, in file order
_COLUMNS: dict[str, type] = {
    "state_ref": np.int64, "next_ref": np.int64, "primitive": np.int8, "rotation": np.int16,
    "row": np.int16, "col": np.int16, "reward": np.float32, "label": np.float32,
    "next_value": np.float32, "future": np.bool_, "predicted": np.float32, "scene_reset": np.bool_,
    "step": np.int64, "replays": np.int32,
}


class ReplayMemory:
    """A bounded FIFO of experiences (the oldest is evicted first) with shared, compressed states."""

    def __init__(self, capacity: int = 10_000) -> None:
        if capacity < 1:
            raise ValueError(f"replay capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self._cols = {name: np.zeros(self.capacity, dtype=dtype) for name, dtype in _COLUMNS.items()}
        self._head = 0  # physical index of the oldest experience
        self._size = 0
        self._states: dict[int, EncodedState] = {}
        self._refcount: dict[int, int] = {}
        self._next_state_id = 0
        self._last_next: tuple[Observation, int] | None = None  # to share s' with the next s
        # Decoded states by id: replay draws the same recent states again and again (the tail: the last 64),
        # and decoding two PNGs per state cost more than the update's forward pass. A state id's bytes
        # never change, so a cached decode is exactly a fresh one. ~350 KB per 224 x 224 state.
        self._decoded: OrderedDict[int, Observation] = OrderedDict()
        self.decode_cache_states = DECODE_CACHE_STATES
        self.total_added = 0

    # -- bookkeeping -------------------------------------------------------------------------------

    def __len__(self) -> int:
        return self._size

    def _physical(self, logical) -> np.ndarray:
        logical = np.asarray(logical, dtype=np.int64)
        if logical.size and (logical.min() < 0 or logical.max() >= self._size):
            raise IndexError(f"replay index out of range 0..{self._size - 1}")
        return (self._head + logical) % self.capacity

    def column(self, name: str) -> np.ndarray:
        """A copy of one column in logical order (oldest first)."""
        return self._cols[name][self._physical(np.arange(self._size))]

    def surprise(self) -> np.ndarray:
        """|latest prediction - label| per experience, oldest first."""
        return np.abs(self.column("predicted") - self.column("label")).astype(np.float64)

    @property
    def state_bytes(self) -> int:
        return sum(s.nbytes for s in self._states.values())

    def bytes_per_experience(self) -> float:
        return self.state_bytes / max(1, self._size)

    def _store(self, obs: Observation) -> int:
        if self._last_next is not None and self._last_next[0] is obs and self._last_next[1] in self._states:
            state_id = self._last_next[1]
        else:
            encoded = encode_state(obs, MAX_STATE_BYTES)
            state_id = self._next_state_id
            self._next_state_id += 1
            self._states[state_id] = encoded
            self._refcount[state_id] = 0
        self._refcount[state_id] += 1
        return state_id

    def _release(self, state_id: int) -> None:
        if state_id < 0:
            return
        self._refcount[state_id] -= 1
        if self._refcount[state_id] <= 0:
            del self._refcount[state_id]
            del self._states[state_id]
            self._decoded.pop(state_id, None)

    # -- adding and reading ------------------------------------------------------------------------

    def add(self, state: Observation, primitive: int, rotation: int, row: int, col: int, reward: float,
            label: float, next_state: Observation | None = None, next_value: float = 0.0,
            future: bool = False, predicted: float = 0.0, scene_reset: bool = False, step: int = 0,
            side: bool = False) -> int:
        """Append one experience (evicting the oldest when full); returns its logical index. `side`: an
        experience beside the stream (e.g. a hindsight relabelling), which leaves the link to the last s'
        in place, so that the next experience's state is still stored once."""
        state_ref = self._store(state)
        next_ref = self._store(next_state) if next_state is not None else -1
        if not side:
            self._last_next = (next_state, next_ref) if next_state is not None else None
        if self._size == self.capacity:
            old = self._head
            self._release(int(self._cols["state_ref"][old]))
            self._release(int(self._cols["next_ref"][old]))
            self._head = (self._head + 1) % self.capacity
            self._size -= 1
        slot = (self._head + self._size) % self.capacity
        values = dict(state_ref=state_ref, next_ref=next_ref, primitive=primitive, rotation=rotation, row=row,
                      col=col, reward=reward, label=label, next_value=next_value, future=future,
                      predicted=predicted, scene_reset=scene_reset, step=step, replays=0)
        for name, value in values.items():
            self._cols[name][slot] = value
        self._size += 1
        self.total_added += 1
        return self._size - 1

    def _decode(self, state_id: int) -> Observation:
        obs = self._decoded.get(state_id)
        if obs is None:
            obs = decode_state(self._states[state_id])
            self._decoded[state_id] = obs
            while len(self._decoded) > self.decode_cache_states:
                self._decoded.popitem(last=False)
        else:
            self._decoded.move_to_end(state_id)
        return obs

    def get(self, indices, next_states: bool = True) -> list[Sample]:
        """Decode the experiences at the given logical indices (their s' too unless `next_states` is False,
        when Sample.next_state is None). Samples of one state share its (read-only by convention) arrays."""
        samples = []
        for logical, phys in zip(np.asarray(indices, dtype=np.int64), self._physical(indices)):
            c = {name: col[phys] for name, col in self._cols.items()}
            next_ref = int(c["next_ref"])
            samples.append(Sample(
                index=int(logical), state=self._decode(int(c["state_ref"])),
                next_state=self._decode(next_ref) if next_ref >= 0 and next_states else None,
                primitive=int(c["primitive"]), rotation=int(c["rotation"]), row=int(c["row"]), col=int(c["col"]),
                reward=float(c["reward"]), label=float(c["label"]), next_value=float(c["next_value"]),
                future=bool(c["future"]), predicted=float(c["predicted"]),
            ))
        return samples

    def update(self, indices, predicted=None, label=None, next_value=None) -> None:
        """Refresh predictions (surprise) and, after relabelling, labels of replayed experiences."""
        phys = self._physical(indices)
        self._cols["replays"][phys] += 1
        if predicted is not None:
            self._cols["predicted"][phys] = np.asarray(predicted, dtype=np.float32)
        if label is not None:
            self._cols["label"][phys] = np.asarray(label, dtype=np.float32)
        if next_value is not None:
            self._cols["next_value"][phys] = np.asarray(next_value, dtype=np.float32)

    # -- persistence -------------------------------------------------------------------------------

    def state_dict(self) -> dict[str, np.ndarray]:
        """Everything as plain numpy arrays (what `save` writes)."""
        arrays = {name: self.column(name) for name in _COLUMNS}
        ids = np.array(sorted(self._states), dtype=np.int64)
        arrays["state_ids"] = ids
        arrays["state_stamps"] = np.array([self._states[i].stamp_ns for i in ids], dtype=np.int64)
        for part in ("color", "depth", "mask"):
            blobs = [getattr(self._states[i], part) for i in ids]
            arrays[f"{part}_offsets"] = np.concatenate([[0], np.cumsum([len(b) for b in blobs])]).astype(np.int64)
            arrays[f"{part}_blob"] = np.frombuffer(b"".join(blobs), dtype=np.uint8)
        meta = {"format": FORMAT, "capacity": self.capacity, "next_state_id": self._next_state_id,
                "total_added": self.total_added}
        arrays["meta"] = np.array(json.dumps(meta))
        return arrays

    def save(self, path: str | os.PathLike) -> None:
        """Write atomically: temporary file in the same directory, fsync, os.replace."""
        atomic_write(Path(path), lambda f: np.savez(f, **self.state_dict()))

    @classmethod
    def load(cls, path: str | os.PathLike, capacity: int | None = None) -> ReplayMemory:
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {key: data[key] for key in data.files}
        except FileNotFoundError:
            raise ReplayFormatError(f"{path}: no such replay file") from None
        except Exception as exc:  # zipfile.BadZipFile, ValueError (pickled object arrays), OSError, EOFError
            raise ReplayFormatError(f"{path}: not a readable replay file ({type(exc).__name__}: {exc})") from None
        return cls.from_state_dict(arrays, capacity, source=str(path))

    @classmethod
    def from_state_dict(cls, arrays: dict[str, np.ndarray], capacity: int | None = None,
                        source: str = "replay state") -> ReplayMemory:
        def fail(why: str):
            raise ReplayFormatError(f"{source}: {why}")

        required = set(_COLUMNS) | {"meta", "state_ids", "state_stamps"} | {
            f"{p}_{k}" for p in ("color", "depth", "mask") for k in ("offsets", "blob")}
        missing = sorted(required - set(arrays))
        if missing:
            fail(f"missing arrays {missing} (not a {FORMAT} file?)")
        try:
            meta = json.loads(str(arrays["meta"]))
        except (json.JSONDecodeError, TypeError):
            fail("unreadable metadata")
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            fail(f"format {meta.get('format') if isinstance(meta, dict) else meta!r}, expected {FORMAT}")
        size = len(arrays["state_ref"])
        for name, dtype in _COLUMNS.items():
            if arrays[name].shape != (size,) or arrays[name].dtype != np.dtype(dtype):
                fail(f"column {name} is {arrays[name].shape} {arrays[name].dtype}, expected ({size},) {np.dtype(dtype)}")
        ids = arrays["state_ids"]
        if ids.ndim != 1 or ids.dtype != np.int64 or arrays["state_stamps"].shape != ids.shape:
            fail("state index arrays malformed")
        memory = cls(capacity if capacity is not None else int(meta.get("capacity", max(size, 1))))
        parts = {}
        for part in ("color", "depth", "mask"):
            offsets, blob = arrays[f"{part}_offsets"], arrays[f"{part}_blob"]
            if (offsets.shape != (len(ids) + 1,) or blob.dtype != np.uint8 or offsets[0] != 0
                    or offsets[-1] != blob.size or np.any(np.diff(offsets) < 0)):
                fail(f"{part} blob offsets inconsistent")
            raw = blob.tobytes()
            parts[part] = [raw[offsets[k]:offsets[k + 1]] for k in range(len(ids))]
        for k, state_id in enumerate(ids.tolist()):
            memory._states[state_id] = EncodedState(parts["color"][k], parts["depth"][k], parts["mask"][k],
                                                    int(arrays["state_stamps"][k]))
        known = set(memory._states)
        refs = np.concatenate([arrays["state_ref"], arrays["next_ref"][arrays["next_ref"] >= 0]])
        if not set(refs.tolist()) <= known:
            fail("experiences refer to states that are not stored")
        # keep the newest `capacity` experiences; states no kept experience refers to are dropped
        start = max(0, size - memory.capacity)
        for name in _COLUMNS:
            memory._cols[name][: size - start] = arrays[name][start:]
        memory._size = size - start
        kept_next = arrays["next_ref"][start:]
        for ref in np.concatenate([arrays["state_ref"][start:], kept_next[kept_next >= 0]]).tolist():
            memory._refcount[ref] = memory._refcount.get(ref, 0) + 1
        for state_id in list(memory._states):
            if state_id not in memory._refcount:
                del memory._states[state_id]
        memory._next_state_id = max(int(meta.get("next_state_id", 0)), (max(known) + 1) if known else 0)
        memory.total_added = int(meta.get("total_added", size))
        return memory




# -- sampling strategies ---------------------------------------------------------------------------


class ReplaySampler(ABC):
    """Chooses which stored experiences an update replays."""

    name: ClassVar[str]

    @abstractmethod
    def probabilities(self, memory: ReplayMemory) -> np.ndarray:
        """Probability of each index (oldest = 0) on one draw; all zeros when nothing can be drawn."""

    def sample(self, memory: ReplayMemory, batch_size: int, rng: np.random.Generator) -> np.ndarray:
        """Up to batch_size distinct indices, drawn one by one from `probabilities` without replacement."""
        return _draw(self.probabilities(memory), batch_size, rng)


def _draw(p: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    support = int(np.count_nonzero(p > 0))
    count = min(int(count), support)
    if count <= 0:
        return np.zeros(0, dtype=np.int64)
    return rng.choice(p.size, size=count, replace=False, p=p / p.sum()).astype(np.int64)


class NoReplay(ReplaySampler):
    name = "none"

    def probabilities(self, memory: ReplayMemory) -> np.ndarray:
        return np.zeros(len(memory))

    def sample(self, memory: ReplayMemory, batch_size: int, rng: np.random.Generator) -> np.ndarray:
        return np.zeros(0, dtype=np.int64)


class UniformReplay(ReplaySampler):
    name = "uniform"

    def probabilities(self, memory: ReplayMemory) -> np.ndarray:
        n = len(memory)
        return np.full(n, 1.0 / n) if n else np.zeros(0)


def power_rank_probabilities(n: int, exponent: float) -> np.ndarray:
    """P(rank k), k = 0..n-1, of floor(u n) with u ~ Power(exponent), i.e. CDF F(u) = u^exponent.

    P(k) = ((k + 1) / n)^a - (k / n)^a: strictly increasing in k for a > 1, uniform for a = 1. (VPG draws
    round(u (n - 1)), which gives the two end ranks half a bin each, so there its most surprising
    experience is drawn less often than the second; flooring keeps the order strict.)
    """
    if n <= 0:
        return np.zeros(0)
    k = np.arange(n + 1, dtype=np.float64) / n
    return np.diff(k ** exponent)


class PrioritizedReplay(ReplaySampler):
    """VPG's surprise-prioritized replay (rank-based power law over |prediction - label|)."""

    name = "prioritized"

    def __init__(self, exponent: float = 2.0) -> None:
        if not exponent >= 1.0:
            raise ValueError(f"priority exponent must be >= 1 (1 = uniform), got {exponent}")
        self.exponent = float(exponent)

    def probabilities(self, memory: ReplayMemory) -> np.ndarray:
        surprise = memory.surprise()
        order = np.argsort(surprise, kind="stable")  # ascending surprise; ties: older ranks lower
        p = np.zeros(len(surprise))
        p[order] = power_rank_probabilities(len(surprise), self.exponent)
        return p


class TailReplay(ReplaySampler):
    """Uniform over the most recent `tail_length` experiences (the replay tail)."""

    name = "tail"

    def __init__(self, tail_length: int = 64) -> None:
        if tail_length < 1:
            raise ValueError(f"tail_length must be >= 1, got {tail_length}")
        self.tail_length = int(tail_length)

    def probabilities(self, memory: ReplayMemory) -> np.ndarray:
        n = len(memory)
        p = np.zeros(n)
        tail = min(n, self.tail_length)
        if tail:
            p[n - tail:] = 1.0 / tail
        return p


class TailPrioritizedReplay(ReplaySampler):
    """Each draw: from the tail with probability `tail_fraction`, else prioritized over all."""

    name = "tail_prioritized"

    def __init__(self, tail_length: int = 64, tail_fraction: float = 0.5, exponent: float = 2.0) -> None:
        if not 0.0 <= tail_fraction <= 1.0:
            raise ValueError(f"tail_fraction must be in [0, 1], got {tail_fraction}")
        self.tail = TailReplay(tail_length)
        self.prioritized = PrioritizedReplay(exponent)
        self.tail_fraction = float(tail_fraction)

    def probabilities(self, memory: ReplayMemory) -> np.ndarray:
        if not len(memory):
            return np.zeros(0)
        f = self.tail_fraction
        return f * self.tail.probabilities(memory) + (1.0 - f) * self.prioritized.probabilities(memory)

    def sample(self, memory: ReplayMemory, batch_size: int, rng: np.random.Generator) -> np.ndarray:
        n = len(memory)
        batch_size = min(int(batch_size), n)
        if batch_size <= 0:
            return np.zeros(0, dtype=np.int64)
        from_tail = int(rng.binomial(batch_size, self.tail_fraction))
        chosen = _draw(self.tail.probabilities(memory), from_tail, rng)
        p = self.prioritized.probabilities(memory)
        p[chosen] = 0.0
        rest = _draw(p, batch_size - chosen.size, rng)
        return np.concatenate([chosen, rest])


def make_sampler(name: str, tail_length: int = 64, tail_fraction: float = 0.5,
                 priority_exponent: float = 2.0) -> ReplaySampler:
    """The sampler of strategy `name` (one of REPLAY_STRATEGIES)."""
    if name == "none":
        return NoReplay()
    if name == "uniform":
        return UniformReplay()
    if name == "prioritized":
        return PrioritizedReplay(priority_exponent)
    if name == "tail":
        return TailReplay(tail_length)
    if name == "tail_prioritized":
        return TailPrioritizedReplay(tail_length, tail_fraction, priority_exponent)
    raise ValueError(f"unknown replay strategy {name!r} (one of {', '.join(REPLAY_STRATEGIES)})")

