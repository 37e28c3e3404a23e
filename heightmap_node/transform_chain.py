"""A small tf buffer: transforms kept per child frame, chains composed, looked up at a stamp (pure: no rclpy).

What `/tf` and `/tf_static` carry (tf2_msgs/TFMessage) is one edge per transform, `parent` -> `child`:
the pose of `child` in `parent`. A frame has one parent (a tree, as in tf2); the latest message to name a
child sets its parent, and a new parent, or a switch between static and moving, starts its history afresh.

Lookup of `source` in `target` at a stamp walks both frames up to their common ancestor and composes the
edges on the way, each edge taken at the stamp:

- a static edge (from `/tf_static`) holds at every stamp;
- a moving edge (from `/tf`) is interpolated between its samples either side of the stamp (translation
  linearly, rotation by slerp, as tf2 does), the nearer of the two at most `max_age_ns` from the stamp;
  after its last sample that sample holds for `max_age_ns` (latest-before, never extrapolated). Farther
  than that the chain is *stale*. A stamp before the first sample kept, or a frame no transform names, is
  an error too: never a pose from a guess.

Each error is a `TransformError` whose text says which edge failed and why.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np

from cell_contract.geometry import quaternion_problem, quaternion_to_matrix

HISTORY_NS = 10 * 10**9  # tf2's default cache time: older samples of a moving frame are forgotten
MAX_SAMPLES = 1000  # per moving frame, whatever its rate
MAX_FRAMES = 10_000  # frames kept at all; a stream of made-up names cannot grow the buffer for ever
# The one reason a lookup can still succeed later, by itself, for a frame already received: a newer /tf.
STALE, MISSING = "stale", "missing"


class TransformError(ValueError):
    """No trustworthy transform: `kind` is STALE (samples too old for the stamp) or MISSING (no chain)."""

    def __init__(self, reason: str, kind: str = MISSING):
        super().__init__(reason)
        self.kind = kind


def quaternion_multiply(a, b) -> tuple[float, float, float, float]:
    """Hamilton product a * b of (x, y, z, w) quaternions: rotate by b, then by a."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def rotate(q, v) -> tuple[float, float, float]:
    """Vector v rotated by the unit quaternion q (plain floats: a chain is a few edges, numpy would cost more)."""
    x, y, z, w = q
    vx, vy, vz = v
    # v + 2 w (u x v) + 2 u x (u x v), u = (x, y, z)
    cx, cy, cz = y * vz - z * vy, z * vx - x * vz, x * vy - y * vx
    return (vx + 2.0 * (w * cx + y * cz - z * cy),
            vy + 2.0 * (w * cy + z * cx - x * cz),
            vz + 2.0 * (w * cz + x * cy - y * cx))


def _unit(q) -> tuple[float, float, float, float]:
    norm = math.sqrt(sum(c * c for c in q))
    return tuple(c / norm for c in q)


def slerp(a, b, fraction: float) -> tuple[float, float, float, float]:
    """Unit quaternion a fraction of the way from a to b along the shorter arc."""
    dot = sum(p * q for p, q in zip(a, b))
    if dot < 0.0:  # q and -q are one rotation: take the short way
        b, dot = tuple(-c for c in b), -dot
    if dot > 0.9995:  # nearly equal: the normalised chord is exact to rounding
        return _unit(tuple(p + fraction * (q - p) for p, q in zip(a, b)))
    angle = math.acos(min(dot, 1.0))
    wa, wb = math.sin((1.0 - fraction) * angle), math.sin(fraction * angle)
    return _unit(tuple((wa * p + wb * q) / math.sin(angle) for p, q in zip(a, b)))


@dataclass(frozen=True)
class RigidTransform:
    """Pose of a child frame in its parent: translation (m) and unit quaternion (x, y, z, w), float64."""

    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)

    def matrix(self) -> np.ndarray:
        return quaternion_to_matrix(*self.rotation)

    def then(self, child: RigidTransform) -> RigidTransform:
        """parent->self composed with self->child: the child's pose in this transform's parent."""
        moved = rotate(self.rotation, child.translation)
        t = tuple(a + b for a, b in zip(self.translation, moved))
        return RigidTransform(t, _unit(quaternion_multiply(self.rotation, child.rotation)))

    def inverse(self) -> RigidTransform:
        x, y, z, w = self.rotation
        back = (-x, -y, -z, w)
        return RigidTransform(tuple(-c for c in rotate(back, self.translation)), back)

    def interpolate(self, other: RigidTransform, fraction: float) -> RigidTransform:
        t = tuple(a + fraction * (b - a) for a, b in zip(self.translation, other.translation))
        return RigidTransform(t, slerp(self.rotation, other.rotation, fraction))


def checked_transform(translation, rotation) -> RigidTransform:
    """A transform from message values; ValueError when they are not finite or the quaternion not unit length."""
    t = np.asarray(translation, dtype=float).reshape(-1)
    q = np.asarray(rotation, dtype=float).reshape(-1)
    if t.size != 3 or q.size != 4:
        raise ValueError(f"transform needs 3 translation and 4 rotation values, got {t.size} and {q.size}")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"translation is not finite: {t.tolist()}")
    problem = quaternion_problem(*q)
    if problem:
        raise ValueError(problem)
    return RigidTransform(tuple(float(v) for v in t), tuple(float(v) for v in q / np.linalg.norm(q)))


@dataclass
class _Edge:
    """Everything known about one child frame: its parent and its samples, oldest first."""

    parent: str
    static: bool
    stamps: list[int] = field(default_factory=list)
    transforms: list[RigidTransform] = field(default_factory=list)


def _seconds(ns: int) -> str:
    return f"{ns * 1e-9:.3f} s"


class TransformBuffer:
    """Transforms by child frame, with `lookup(target, source, stamp_ns, max_age_ns)`."""

    def __init__(self, history_ns: int = HISTORY_NS, max_samples: int = MAX_SAMPLES):
        self.history_ns = int(history_ns)
        self.max_samples = int(max_samples)
        self._edges: dict[str, _Edge] = {}

    def frames(self) -> set[str]:
        return set(self._edges) | {edge.parent for edge in self._edges.values()}

    def add(self, parent: str, child: str, stamp_ns: int, transform: RigidTransform, static: bool) -> None:
        """Keep one transform; ValueError (nothing kept) when the frame names make no tree edge."""
        if not parent or not child:
            raise ValueError(f"transform with an empty frame name: {parent!r} -> {child!r}")
        if parent == child:
            raise ValueError(f"transform of frame {child!r} to itself")
        edge = self._edges.get(child)
        if edge is None or edge.parent != parent or edge.static != static:
            if edge is None and len(self._edges) >= MAX_FRAMES:
                raise ValueError(f"more than {MAX_FRAMES} frames: {child!r} not kept")
            edge = self._edges[child] = _Edge(parent, static)
        if static:
            edge.stamps, edge.transforms = [int(stamp_ns)], [transform]
            return
        if edge.stamps and stamp_ns < edge.stamps[-1] - self.history_ns:
            # Older than anything kept could be: the publisher's clock went back (a restarted sim, a bag
            # replayed again). tf2 clears its buffer then; this frame's history restarts.
            edge.stamps, edge.transforms = [], []
        i = bisect.bisect_left(edge.stamps, stamp_ns)
        if i < len(edge.stamps) and edge.stamps[i] == stamp_ns:
            edge.transforms[i] = transform  # republished at the same stamp: the newer value wins
        else:
            edge.stamps.insert(i, int(stamp_ns))
            edge.transforms.insert(i, transform)
        keep_from = bisect.bisect_left(edge.stamps, edge.stamps[-1] - self.history_ns)
        keep_from = max(keep_from, len(edge.stamps) - self.max_samples)
        if keep_from > 0:
            del edge.stamps[:keep_from], edge.transforms[:keep_from]

    def _edge_at(self, child: str, stamp_ns: int, max_age_ns: int) -> RigidTransform:
        edge = self._edges[child]
        if edge.static:
            return edge.transforms[0]
        name = f"{edge.parent!r} -> {child!r}"
        after = bisect.bisect_right(edge.stamps, stamp_ns)  # samples [after:] are later than the stamp
        if after == 0:
            raise TransformError(f"transform {name} is not known at {_seconds(stamp_ns)}: the earliest kept is "
                                 f"{_seconds(edge.stamps[0])}")
        before = after - 1
        age = stamp_ns - edge.stamps[before]
        if age == 0:
            return edge.transforms[before]
        gap = age if after == len(edge.stamps) else min(age, edge.stamps[after] - stamp_ns)
        if gap > max_age_ns:
            where = "latest sample at or before" if after == len(edge.stamps) else "nearest sample to"
            raise TransformError(f"transform {name} is stale: its {where} the frame ({_seconds(stamp_ns)}) is "
                                 f"{gap * 1e-9:.3f} s from it (max_transform_age {max_age_ns * 1e-9:g} s)", STALE)
        if after == len(edge.stamps):
            return edge.transforms[before]
        fraction = age / (edge.stamps[after] - edge.stamps[before])
        return edge.transforms[before].interpolate(edge.transforms[after], fraction)

    def _ancestors(self, frame: str) -> list[str]:
        """frame, its parent, ... up to a frame without a parent."""
        chain, seen = [frame], {frame}
        while chain[-1] in self._edges:
            parent = self._edges[chain[-1]].parent
            if parent in seen:
                raise TransformError(f"frames {' -> '.join(chain + [parent])} form a loop")
            chain.append(parent)
            seen.add(parent)
        return chain

    def _to_ancestor(self, chain: list[str], stamp_ns: int, max_age_ns: int) -> RigidTransform:
        """Pose of chain[0] in chain[-1]."""
        pose = RigidTransform()
        for child in reversed(chain[:-1]):
            pose = pose.then(self._edge_at(child, stamp_ns, max_age_ns))
        return pose

    def lookup(self, target: str, source: str, stamp_ns: int, max_age_ns: int) -> RigidTransform:
        """Pose of frame `source` in frame `target` at `stamp_ns`; TransformError with the reason when there is none."""
        if source == target:
            return RigidTransform()
        for frame in (source, target):
            if frame not in self._edges and not any(edge.parent == frame for edge in self._edges.values()):
                raise TransformError(f"frame {frame!r} is not in the transforms received on /tf and /tf_static"
                                     + (f" (known: {', '.join(sorted(self.frames())[:8])})" if self._edges else ""))
        up_source, up_target = self._ancestors(source), self._ancestors(target)
        common = next((frame for frame in up_source if frame in set(up_target)), None)
        if common is None:
            raise TransformError(f"frames {source!r} and {target!r} are not connected: their chains end at "
                                 f"{up_source[-1]!r} and {up_target[-1]!r}")
        source_in_common = self._to_ancestor(up_source[: up_source.index(common) + 1], stamp_ns, max_age_ns)
        target_in_common = self._to_ancestor(up_target[: up_target.index(common) + 1], stamp_ns, max_age_ns)
        return target_in_common.inverse().then(source_in_common)
