"""A Rerun recording (.rrd) read back with Rerun's own reader, entity by entity: its archetypes, rows, timelines,
and the small components' values (image formats, texts, scalars, camera models)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import rerun.chunk as rrc

VALUE_COMPONENTS = ("format", "text", "level", "scalars", "resolution", "image_from_camera", "labels", "meter")
INDEX_COLUMNS = ("rerun.controls.RowId", "log_time")


@dataclass
class EntityRows:
    rows: int = 0
    static: bool = False
    archetypes: set = field(default_factory=set)
    timelines: set = field(default_factory=set)
    values: dict = field(default_factory=dict)  # component -> one value per row, a single instance unwrapped
    lengths: dict = field(default_factory=dict)  # component -> the number of instances in each row
    times: dict = field(default_factory=dict)  # timeline -> one value per row


def read_rrd(path: Path, extra=()) -> dict[str, EntityRows]:
    """`extra`: more components whose values to keep (e.g. 'positions': large for a point cloud)."""
    entities: dict[str, EntityRows] = {}
    for chunk in rrc.RrdReader(str(path)).store().stream().to_chunks():
        batch = chunk.to_record_batch()
        entity = entities.setdefault(chunk.entity_path, EntityRows())
        entity.rows += batch.num_rows
        entity.static |= chunk.is_static
        entity.timelines.update(chunk.timeline_names)
        for name in batch.schema.names:
            column, meta = batch.column(name), batch.schema.field(name).metadata or {}
            if name in INDEX_COLUMNS:
                continue
            if name in chunk.timeline_names:  # sequences as numbers, durations as nanoseconds
                entity.times.setdefault(name, []).extend(column.cast("int64").to_pylist())
                continue
                continue
            if b"rerun:archetype" in meta:
                entity.archetypes.add(meta[b"rerun:archetype"].decode().rsplit(".", 1)[-1])
            component = name.split(":", 1)[-1]
            if hasattr(column, "value_lengths"):
                entity.lengths.setdefault(component, []).extend(column.value_lengths().to_pylist())
            if component in VALUE_COMPONENTS or component in extra:
                entity.values.setdefault(component, []).extend(_one(v) for v in column.to_pylist())
    return entities


def _one(value):
    """A row of a single instance as that instance."""
    return value[0] if isinstance(value, list) and len(value) == 1 else value
