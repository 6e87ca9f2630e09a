"""Read an .rrd back with rerun's own reader (`rerun.chunk.RrdReader`), per entity, for the viz tests."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pyarrow as pa
from rerun.chunk import RrdReader


@dataclass
class Entity:
    """One entity path: its static components and its temporal rows (in logging order)."""

    static: dict[str, Any] = field(default_factory=dict)  # component -> value of the static row
    rows: dict[str, int] = field(default_factory=lambda: defaultdict(int))  # timeline -> number of rows
    times: dict[str, list] = field(default_factory=lambda: defaultdict(list))  # timeline -> values per row
    columns: dict[str, list] = field(default_factory=lambda: defaultdict(list))  # component -> value per row


@dataclass
class Rrd:
    recording_ids: list[str]
    application_ids: list[str]
    blueprints: int
    entities: dict[str, Entity]

    def __getitem__(self, path: str) -> Entity:
        return self.entities["/" + path.lstrip("/")]


def _values(column: pa.Array) -> list:
    """Python values; timestamps (e.g. rerun's log_time) as integer nanoseconds."""
    if pa.types.is_timestamp(column.type):
        column = column.cast(pa.int64())
    return column.to_pylist()


def load_rrd(path: str | Path) -> Rrd:
    """Every chunk of the file's (first) recording, grouped by entity; values as Python lists."""
    reader = RrdReader(path)
    recordings = reader.recordings()
    entities: dict[str, Entity] = defaultdict(Entity)
    temporal: dict[str, list[pa.RecordBatch]] = defaultdict(list)
    for chunk in reader.stream():
        batch = chunk.to_record_batch()
        entity = entities[chunk.entity_path]
        if chunk.is_static:
            for name in batch.schema.names:
                if ":" in name:
                    entity.static[name] = batch.column(name).to_pylist()[-1]
        else:
            temporal[chunk.entity_path].append(batch)
    for path, batches in temporal.items():
        entity = entities[path]
        rows = []
        for batch in batches:
            ids = batch.column("rerun.controls.RowId").to_pylist()
            cols = {name: _values(batch.column(name)) for name in batch.schema.names
                    if name != "rerun.controls.RowId"}
            timelines = [n for n in batch.schema.names
                         if (batch.schema.field(n).metadata or {}).get(b"rerun:kind") == b"index"]
            for k, row_id in enumerate(ids):
                rows.append((row_id, {n: v[k] for n, v in cols.items()}, timelines))
        rows.sort(key=lambda r: r[0])  # RowIds grow in logging order
        for _, values, timelines in rows:
            for name, value in values.items():
                if name in timelines:
                    entity.rows[name] += 1
                    entity.times[name].append(value)
                else:
                    entity.columns[name].append(value)
    return Rrd([r.recording_id for r in recordings], [r.application_id for r in recordings],
               len(reader.blueprints()), dict(entities))
