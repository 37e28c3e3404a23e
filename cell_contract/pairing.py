"""Pairing colour and depth images by exact stamp (pure; the heightmap and policy nodes both do it).

Each topic arrives in stamp order, so once a pair is complete every older unpaired image on either
topic can no longer find its partner and is retired. Queues are bounded (the first received goes first).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Generic, TypeVar

Item = TypeVar("Item")
KINDS = ("color", "depth")


class StampPairer(Generic[Item]):
    """Holds unpaired colour and depth items until the other of the same stamp comes."""

    def __init__(self, capacity: int, on_unpaired: Callable[[int], None] | None = None) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self.on_unpaired = on_unpaired or (lambda stamp: None)
        self._queues: dict[str, dict[int, Item]] = {kind: {} for kind in KINDS}

    def offer(self, kind: str, stamp_ns: int, item: Item) -> tuple[Item, Item] | None:
        """Add one item; the (colour, depth) pair when it completes one, else None."""
        mine = self._queues[kind]
        other = self._queues["depth" if kind == "color" else "color"]
        partner = other.pop(stamp_ns, None)
        if partner is None:
            mine[stamp_ns] = item
            while len(mine) > self.capacity:
                # the first received, not the lowest stamp: a bogus far-future stamp must not keep its place
                oldest = next(iter(mine))
                del mine[oldest]
                self.on_unpaired(oldest)
            return None
        for queue in (mine, other):
            for old in [s for s in queue if s < stamp_ns]:
                del queue[old]
                self.on_unpaired(old)
        return (item, partner) if kind == "color" else (partner, item)

    def clear(self) -> None:
        for queue in self._queues.values():
            queue.clear()

    def __len__(self) -> int:
        return sum(len(queue) for queue in self._queues.values())
