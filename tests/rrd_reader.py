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


@dataclass
class View:
    """One view of a blueprint: its class ("2D", "Graph", "TimeSeries", ...), name, origin, content
    query, and its properties (archetype -> component -> value, e.g. "TimeAxis" -> "TimeAxis:view_range")."""

    kind: str
    name: str | None
    origin: str
    contents: list[str]
    properties: dict[str, dict[str, Any]] = field(default_factory=lambda: defaultdict(dict))

    def shows(self, path: str) -> bool:
        """Whether the content query takes entity `path` (rules "+ pattern" / "- pattern", `$origin`,
        a trailing "/**" for the subtree; exclusions win)."""
        path = "/" + path.strip("/")
        taken = False
        for rule in self.contents:
            rule = rule.strip()
            sign, pattern = (rule[0], rule[1:].strip()) if rule[:1] in "+-" else ("+", rule)
            pattern = "/" + pattern.replace("$origin", self.origin).strip("/")
            if pattern.endswith("/**"):
                base = pattern[:-3] or "/"
                hit = path == base or path.startswith(base.rstrip("/") + "/")
            else:
                hit = path == pattern
            if hit and sign == "-":
                return False
            taken |= hit
        return taken


@dataclass
class Blueprint:
    views: list[View]
    panels: dict[str, dict[str, Any]]  # "time_panel" / "blueprint_panel" / ... -> component -> value

    def showing(self, path: str) -> list[View]:
        return [v for v in self.views if v.shows(path)]


def _blueprint_chunks(reader: RrdReader, which: int | None) -> list[Any]:
    """The chunks of the `which`-th blueprint store, or of the last one sent (the latest row ids)."""
    stores = [list(reader.stream(store=s)) for s in reader.blueprints()]
    if which is not None:
        return stores[which]
    return max(stores, key=lambda chunks: max(max(c.to_record_batch().column("rerun.controls.RowId").to_pylist())
                                              for c in chunks))


def load_blueprint(path: str | Path, which: int | None = None) -> Blueprint:
    """A blueprint of the file (the last one sent, unless `which` picks one): its views and panels."""
    reader = RrdReader(path)
    values: dict[str, dict[str, Any]] = defaultdict(dict)  # blueprint entity -> component -> last value
    for chunk in _blueprint_chunks(reader, which):
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if ":" in name:
                values[chunk.entity_path.lstrip("/")][name] = batch.column(name).to_pylist()[-1]
    views = {}
    for entity, comps in values.items():
        if entity.startswith("view/") and entity.count("/") == 1:
            origin = "/" + comps["ViewBlueprint:space_origin"][0].strip("/")
            contents = values.get(f"{entity}/ViewContents", {}).get("ViewContents:query", ["$origin/**"])
            name = comps.get("ViewBlueprint:display_name")
            views[entity] = View(comps["ViewBlueprint:class_identifier"][0], name[0] if name else None, origin,
                                 contents)
    for entity, comps in values.items():
        owner, _, archetype = entity.rpartition("/")
        if owner in views and archetype != "ViewContents":
            views[owner].properties[archetype].update(comps)
    panels = {e: c for e, c in values.items() if e.endswith("_panel")}
    return Blueprint(list(views.values()), panels)
