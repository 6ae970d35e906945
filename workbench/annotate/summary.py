"""Tags per error event, as pure data for the report: failures grouped by tag, human vs auto.

:func:`tags_by_event` answers, for the report's events (keyed by the shared event id of
:func:`workbench.analysis.events.event_ids`), which tags apply to each: the tags made on the
event itself (the review page, ``annotate add --event``, ``annotate auto``), and the tags made
on what the event is about: its GT object or its track at that frame (``--gt``, ``--track``,
frame ranges included) and frame ranges covering it (``--frames``). :func:`group_by_tag` and
:func:`source_split` turn that into the report's table; :class:`TagTable` is that table as
counts, which add up over disjoint sets of events (a report whose page lists some of its
events counts the tags of all of them, a sequence at a time). Reading never writes the
database (it opens read-only; a missing file means no tags).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from workbench.annotate.references import parse_event_id
from workbench.annotate.schema import BUILTIN_TAGS
from workbench.annotate.store import AnnotationStore


@dataclass(frozen=True)
class EventTag:
    """One tag on one event. ``via``: ``event`` when made on the event itself, else the target
    kind it came through (``gt``, ``track``, ``frames``)."""

    event_id: str
    tag: str
    source: str
    author: str
    note: str
    annotation_id: int
    via: str


@dataclass(frozen=True)
class TagGroup:
    """The events carrying one tag; ``human`` / ``auto``: how many carry it from that source
    (an event tagged by both counts in both; ``both`` says how many)."""

    tag: str
    event_ids: tuple[str, ...]
    human: int
    auto: int
    both: int


def tags_by_event(db: str | Path | AnnotationStore, event_ids: Iterable[str], *,
                  data_root: str | Path | None = None,
                  results: str | Path | None = None) -> dict[str, list[EventTag]]:
    """For each event id, the tags that apply (module docstring); events without tags map to
    an empty list. ``data_root`` (recommended) keeps to annotations of that data root;
    ``results`` keeps track-target annotations to that run (track ids are per run)."""
    event_ids = [str(e) for e in event_ids]
    out: dict[str, list[EventTag]] = {e: [] for e in event_ids}
    if not event_ids:
        return out
    store = db if isinstance(db, AnnotationStore) else AnnotationStore(db, readonly=True)
    try:
        root = str(Path(data_root).expanduser().resolve()) if data_root is not None else None
        run = str(Path(results).expanduser().resolve()) if results is not None else None
        for a in store.query(data_root=root, event_ids=event_ids):
            out[a.event_id].append(EventTag(a.event_id, a.tag, a.source, a.author, a.note,
                                            a.id, "event"))
        keys = {e: parse_event_id(e) for e in event_ids}
        by_seq: dict[str, list[str]] = defaultdict(list)
        for e, key in keys.items():
            by_seq[key.seq].append(e)
        for seq, events in by_seq.items():
            others = [a for a in store.query(seq=seq, data_root=root)
                      if a.target in ("gt", "track", "frames")]
            for a in others:
                if a.target == "track" and run is not None and a.results != run:
                    continue
                covered = a.frames
                for e in events:
                    key = keys[e]
                    if key.frame not in covered:
                        continue
                    if a.target == "frames" or (a.target == "gt" and a.gt_id == key.gt_id
                                                and key.gt_id >= 0) \
                            or (a.target == "track" and a.track_id == key.track_id
                                and key.track_id >= 0):
                        out[e].append(EventTag(e, a.tag, a.source, a.author, a.note, a.id,
                                               a.target))
    finally:
        if store is not db:
            store.close()
    return out


def group_by_tag(tags: dict[str, list[EventTag]]) -> list[TagGroup]:
    """Events per tag, built-in vocabulary order first, then added tags by name."""
    events: dict[str, dict[str, set[str]]] = defaultdict(lambda: defaultdict(set))
    for event_id, items in tags.items():
        for t in items:
            events[t.tag][t.source].add(event_id)
    order = [t for t in BUILTIN_TAGS if t in events] + sorted(set(events) - set(BUILTIN_TAGS))
    groups = []
    for tag in order:
        human, auto = events[tag]["human"], events[tag]["auto"]
        ids = tuple(e for e in tags if e in human or e in auto)
        groups.append(TagGroup(tag, ids, len(human), len(auto), len(human & auto)))
    return groups


def source_split(tags: dict[str, list[EventTag]]) -> dict[str, int]:
    """How many events are tagged by a human, automatically only, or not at all."""
    human = sum(any(t.source == "human" for t in items) for items in tags.values())
    tagged = sum(bool(items) for items in tags.values())
    return {"events": len(tags), "human": human, "auto_only": tagged - human,
            "untagged": len(tags) - tagged}


@dataclass(frozen=True)
class TagTable:
    """The report's tag table as counts: ``split`` (:func:`source_split`) and ``rows``, per
    tag (built-in vocabulary order first, then added tags by name) its (events, human, auto,
    both) counts. Tables of disjoint events add up (:meth:`combine`)."""

    split: dict[str, int]
    rows: dict[str, tuple[int, int, int, int]]

    @classmethod
    def of(cls, tags: dict[str, list[EventTag]]) -> TagTable:
        return cls(source_split(tags), {g.tag: (len(g.event_ids), g.human, g.auto, g.both)
                                        for g in group_by_tag(tags)})

    @classmethod
    def combine(cls, tables: Iterable[TagTable]) -> TagTable:
        split = dict.fromkeys(("events", "human", "auto_only", "untagged"), 0)
        rows: dict[str, list[int]] = {}
        for t in tables:
            for k, v in t.split.items():
                split[k] += v
            for tag, counts in t.rows.items():
                rows[tag] = [a + b for a, b in zip(rows.get(tag, [0, 0, 0, 0]), counts,
                                                   strict=True)]
        order = [t for t in BUILTIN_TAGS if t in rows] + sorted(set(rows) - set(BUILTIN_TAGS))
        return cls(split, {tag: tuple(rows[tag]) for tag in order})
