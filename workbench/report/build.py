"""The report's data: runs, partials, metrics, comparison; and the two data files it writes.

:func:`collect` tracks (or loads) every sequence, analyses it (:mod:`workbench.analysis`) and
gathers the totals; :mod:`.data_files` writes ``metrics.json`` and ``errors.csv``. Nothing here
draws: :mod:`.plots`, :mod:`.gallery` and :mod:`.page` do.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from tracker.metrics import (
    ClearMot,
    EvalConfig,
    MotCounts,
    clear_mot,
    evaluate,
)
from tracker.metrics.hota import Hota, evaluate_hota
from tracker.metrics.identity import Identity
from tracker.sequence import Sequence
from workbench.analysis.errors import (
    ErrorTable,
    box_instances,
    read_csv,
    same_events,
)
from workbench.analysis.histograms import ConditionHistogram
from workbench.analysis.pipeline import analyse_sequence
from workbench.analysis.run import eval_config_for, prepare_run
from workbench.report.listing import ErrorCounts
from workbench.report.partial import (
    MATCHING_SEQUENCES,
    DecisionSummary,
    PartialMerge,
    empty_histograms,
    reduce_sequence,
)
from workbench.report.partial_files import all_error_tables, read_partial, write_partial
from workbench.report.sequence_metrics import SequenceMetrics

#: Metrics compared between two runs (ClearMot / HOTA field names).
COMPARED_CLEAR = ("mota", "motp", "precision", "recall", "fp", "fn", "ids", "frag", "tp")

if TYPE_CHECKING:
    from workbench.annotate.summary import TagTable


@dataclass(frozen=True)
class ReportOptions:
    """What to report (the command's options, resolved).

    root: dataset root; seqs: sequence names; dets: detections folder (None: none); cls: KITTI
    class; results: saved result folder (None: run the tracker); model: cost model file (None:
    the class's shipped model); mode: CLEAR MOT / error mode (``2d`` or ``3d``); compare: a
    second run (report folder or result folder), or None; blame: compute the blame (the
    margins are always computed); images: read images for lighting and crops; db: the
    annotation database whose tags the report shows (None: no tags); matching_sequences: the
    most sequences the matching table covers (:mod:`.partial`'s sample; 0: all).
    """

    root: Path
    seqs: tuple[str, ...]
    dets: Path | None
    cls: str
    results: Path | None = None
    model: Path | None = None
    mode: str = "2d"
    compare: Path | None = None
    blame: bool = True
    images: bool = True
    root_is_default: bool = False
    db: Path | None = None
    matching_sequences: int = MATCHING_SEQUENCES


@dataclass(frozen=True, eq=False)
class Comparison:
    """This run against another: metric deltas and the events each run has alone.

    other: what was compared with; deltas: metric -> (this, other); fixed: the other run's
    error rows absent here (list of dicts, the other's errors.csv columns); introduced: the
    event ids of this run's error rows absent there (of all its rows, listed or not).
    """

    other: str
    deltas: dict[str, tuple[float, float]]
    fixed: list[dict[str, str]]
    introduced: np.ndarray

    @property
    def changed(self) -> bool:
        return bool(self.fixed or len(self.introduced)
                    or any(a != b for a, b in self.deltas.values()))


@dataclass(frozen=True, eq=False)
class MatchingReport:
    """The paper's matching table on the report's sequences (:mod:`tracker.learn.matching`):
    ``table`` method -> :class:`~tracker.learn.matching.MatchingResult` (empty when it could
    not be made), ``counts`` of the candidate pairs, ``notes`` (why not, which methods are
    missing, a training error, the sample); ``labelled_sequences``: those with pairs, covered or
    not (:mod:`.partial`'s sample)."""

    table: dict
    counts: dict[str, int]
    notes: list[str]
    labelled_sequences: int = 0


@dataclass(frozen=True, eq=False)
class ReportData:
    """Everything the page shows (see the attributes' names); ``num_frames``: per sequence, its
    number of frames; ``sequences``: each sequence's metrics (spooled; the page's rows kept:
    :class:`~workbench.report.sequence_metrics.SequenceMetrics`), ``hota`` per mode those of
    all sequences; ``missing_sensors``: the sensors some sequence lacks; ``decisions``: the
    decisions' summary (:class:`~workbench.report.partial.DecisionSummary`, None without
    margins); ``identity``: IDF1 / IDP / IDR of all sequences in the report's mode (None
    without labels);
    ``oracle_sources``: per oracle run, its errors by source
    (:func:`workbench.analysis.blame.error_sources`), ``oracle_notes`` the combinations that
    score below a single oracle and why; ``timings_s``: wall time per stage, with the blame
    re-solves (``blame``) apart; ``tags``: per event id, the reviewers' and automatic tags that
    apply (:func:`workbench.annotate.summary.tags_by_event`), of the listed rows; ``tag_table``:
    the tag table of every error event (None without a database); ``partials``: the folder of the
    sequences' partials (the gallery draws from them)."""

    options: ReportOptions
    num_frames: dict[str, int]
    missing_sensors: list[str]
    config: EvalConfig | None
    total: ClearMot | None
    sequences: SequenceMetrics
    hota: dict[str, Hota]
    errors: ErrorTable
    histograms: list[ConditionHistogram]
    oracle_mota: dict[str, float]
    baseline_reproduced: bool | None
    decisions: DecisionSummary | None
    comparison: Comparison | None
    timings_s: dict[str, float] = field(default_factory=dict)
    tags: dict[str, list] = field(default_factory=dict)
    identity: Identity | None = None
    matching: MatchingReport | None = None
    oracle_sources: dict[str, dict[str, int]] = field(default_factory=dict)
    oracle_notes: list[str] = field(default_factory=list)
    models: list[dict] = field(default_factory=list)
    partials: Path | None = None
    error_rows: np.ndarray | None = None
    error_boxes: np.ndarray | None = None
    error_counts: ErrorCounts = field(default_factory=ErrorCounts)
    tag_table: TagTable | None = None

    @property
    def listed_boxes(self) -> np.ndarray:
        """(K,) the error box of each row of ``errors`` among all its frame's (the viewer
        link's ``box``)."""
        if self.error_boxes is None:
            r = self.errors.records
            return box_instances(r.sequence, r.frame, self.errors.error, r.gt_id)
        return self.error_boxes

    @property
    def listed_rows(self) -> np.ndarray:
        """(K,) the 1-based errors.csv row of each row of ``errors``."""
        if self.error_rows is None:
            return np.arange(1, len(self.errors) + 1)
        return self.error_rows

    @property
    def errors_capped(self) -> bool:
        """Whether the page lists fewer rows than errors.csv holds (:mod:`.listing`)."""
        return len(self.errors) < self.error_counts.rows

    @property
    def has_blame(self) -> bool:
        return bool(self.oracle_mota)


def report_config(options: ReportOptions) -> EvalConfig | None:
    """The report's evaluation: the class's, in the report's mode (None for other classes)."""
    base = eval_config_for(options.cls)
    return EvalConfig(cls=base.cls, mode=options.mode) if base is not None else None


def write_partials(options: ReportOptions, folder: Path,
                   progress: Callable[[str], None] | None = None) -> None:
    """Track / load, evaluate and analyse the sequences one at a time and write each one's
    partial into ``folder`` (:mod:`.partial`; ``progress(name)`` after each); the blame and
    margins re-solve with the model each run tracked with (``RunData.model``). Only one
    sequence's analysis is in memory at a time."""
    from tracker.nets.inputs import DEFAULT_CROP_PX

    config = report_config(options)
    matching_inputs = None if options.dets is None else \
        (Path(options.dets), DEFAULT_CROP_PX if options.images else None)
    for name in options.seqs:
        start = time.perf_counter()
        seq = Sequence(options.root, name, detections=options.dets)
        run = prepare_run(seq, options.cls, options.results, options.model)
        tracking_s = time.perf_counter() - start
        analysis = analyse_sequence(run, config, run.model, blame=options.blame,
                                    margins=True, images=options.images)
        start = time.perf_counter()
        partial = reduce_sequence(analysis, config, matching_inputs)
        del analysis, run
        partial.timings_s["tracking"] = tracking_s
        partial.timings_s["partial"] = time.perf_counter() - start
        write_partial(folder, partial)
        if progress is not None:
            progress(name)


def collect(options: ReportOptions, folder: Path,
            progress: Callable[[str], None] | None = None) -> ReportData:
    """:func:`write_partials` into ``folder``, then :func:`merge_partials` of them."""
    write_partials(options, folder, progress)
    return merge_partials(options, folder)


def merge_partials(options: ReportOptions, folder: Path) -> ReportData:
    """The report's data from the partials of ``options.seqs`` in ``folder``, added up one at a
    time in that order (:class:`~workbench.report.partial.PartialMerge`)."""
    timings = {"tracking": 0.0, "conditions": 0.0, "candidates": 0.0, "blame": 0.0,
               "margins": 0.0}
    config = report_config(options)
    merge = PartialMerge(config, options.matching_sequences)
    start = time.perf_counter()
    for name in options.seqs:
        merge.add(read_partial(folder, name, boxes=False))
    for key, value in merge.timings_s.items():
        timings[key] = timings.get(key, 0.0) + value
    total = merge.total()
    hota, identity = merge.hota_totals(), merge.identity_total()
    timings["merge"] = time.perf_counter() - start
    start = time.perf_counter()
    matching = matching_report(options, merge)
    timings["matching"] = time.perf_counter() - start

    errors, error_rows, error_boxes = merge.error_table()
    mota_by_oracle = merge.oracle_mota()
    sources = {name: merge.sources[name] for name in mota_by_oracle}
    reproduced = all(merge.reproduced) if merge.reproduced else None
    tags = {}
    if options.db is not None:
        from workbench.annotate.summary import tags_by_event

        tags = tags_by_event(options.db, errors.event_id.tolist(), data_root=options.root,
                             results=options.results)
    data = ReportData(options, merge.num_frames, sorted(merge.missing), config, total,
                      merge.sequences, hota, errors,
                      merge.histograms if merge.histograms is not None else empty_histograms(),
                      mota_by_oracle, reproduced, merge.decisions, None, timings, tags, identity,
                      matching, sources, merge.oracle_notes(), models_record(options, merge),
                      partials=Path(folder), error_rows=error_rows, error_boxes=error_boxes,
                      error_counts=merge.listing.counts)
    if options.db is not None:
        data = replace(data, tag_table=_all_tags(data))
    if options.compare is not None:
        start = time.perf_counter()
        data = _with_comparison(data, compare_runs(data, options.compare))
        timings["compare"] = time.perf_counter() - start
    return data


def _all_tags(data: ReportData) -> TagTable:
    """The tag table of every error row: the listed rows' tags, or when the page lists fewer,
    one sequence's rows at a time (their event ids read back from the partials), the database
    opened once."""
    from workbench.annotate.store import AnnotationStore
    from workbench.annotate.summary import TagTable, tags_by_event

    if not data.errors_capped:
        return TagTable.of(data.tags)
    o = data.options
    store = AnnotationStore(o.db, readonly=True)
    try:
        return TagTable.combine(
            TagTable.of(tags_by_event(store, table.event_id.tolist(), data_root=o.root,
                                      results=o.results))
            for table in all_error_tables(data))
    finally:
        store.close()


def matching_report(options: ReportOptions, merge: PartialMerge) -> MatchingReport:
    """The matching table (:func:`tracker.learn.matching.table_from_scores`) of the labelled
    sequences' parts (:class:`~workbench.report.partial.MatchingPart`): their detections and
    the run's gate; the match net is the run's learned model where it has one (else classic
    affinities only), appearance affinities come with images."""
    from tracker.learn.matching import table_from_scores

    parts = merge.matching
    names = list(parts)
    if merge.n_evaluated < 2:
        return MatchingReport({}, {}, ["the matching table needs at least two labelled "
                                       "sequences (each one's thresholds are chosen on the "
                                       "others)"])
    if options.dets is None:
        return MatchingReport({}, {}, ["no detections folder: no candidate pairs"])
    learned = all(p.learned for p in parts.values())
    notes = []
    if not learned:
        notes.append("the run's cost model has no match net: classic affinities only")
    else:
        trained = sorted(set().union(*(set(p.trained_on) for p in parts.values()))
                         & set(names))
        if trained:
            notes.append(f"the match net was trained on {', '.join(trained)}: its error there "
                         f"is a training error (a cross-validation fold's model gives held-out "
                         f"errors: python -m tracker.evaluate_matching --model CV_DIR)")
    with_images = all(p.has_images for p in parts.values())
    if not with_images:
        notes.append("no images: no appearance affinities")
    scores = {n: (p.scores if learned else
                  {m: v for m, v in p.scores.items() if m != "match_net"})
              for n, p in parts.items()}
    table, counts = table_from_scores(scores, {n: p.positive for n, p in parts.items()},
                                      with_images, sum(p.true_detections for p in parts.values()))
    if len(parts) < merge.matching_offered:
        notes.append(f"the table covers {len(parts):,} of the {merge.matching_offered:,} "
                     f"labelled sequences: those whose names hash lowest, a sample that does "
                     f"not depend on their order (--matching-sequences N to change the "
                     f"{options.matching_sequences:,}; 0 for all, about 64 KB of memory a "
                     f"sequence)")
    return MatchingReport(table, counts, notes, merge.matching_offered)


def _with_comparison(data: ReportData, comparison: Comparison) -> ReportData:
    return replace(data, comparison=comparison)


# ------------------------------------------------------------------------------ comparison
def compare_runs(data: ReportData, other: Path) -> Comparison:
    """This run against ``other``: a report folder (its metrics.json and errors.csv) or a
    folder of result files, evaluated here on the same sequences and settings."""
    other = Path(other)
    if (other / "metrics.json").is_file() and (other / "errors.csv").is_file():
        metrics = json.loads((other / "metrics.json").read_text())
        other_total = metrics.get("total") or {}
        other_hota = {m: (metrics.get("hota", {}).get(m) or {}).get("total") or {}
                      for m in ("2d", "3d")}
        rows = [r for r in read_csv(other / "errors.csv") if r["sequence"] in data.options.seqs]
    else:
        options = data.options
        rows, totals = [], []
        hota_parts = {}
        for name in options.seqs:
            seq = Sequence(options.root, name, detections=options.dets)
            run = prepare_run(seq, options.cls, other)
            analysis = analyse_sequence(run, data.config, None, blame=False, margins=False,
                                        images=False)
            if analysis.evaluation is None:
                continue
            totals.append(next(iter(analysis.evaluation.counts.values())))
            table = analysis.errors
            r = table.records
            rows += [{"event_id": str(table.event_id[i]), "sequence": str(r.sequence[i]),
                      "frame": str(r.frame[i]), "kind": str(r.kind[i]),
                      "gt_id": str(r.gt_id[i]), "track_id": str(r.track_id[i]),
                      "x1": str(table.box2d_px[i, 0]), "y1": str(table.box2d_px[i, 1]),
                      "x2": str(table.box2d_px[i, 2]), "y2": str(table.box2d_px[i, 3])}
                     for i in range(len(table))]
            hota_parts[name] = (seq.gt, run.tracks)
        other_total = clear_mot(MotCounts.combine(totals)).as_dict() if totals else {}
        other_hota = {}
        if hota_parts:
            gt = {k: v[0] for k, v in hota_parts.items()}
            tracks = {k: v[1] for k, v in hota_parts.items()}
            frames = {k: Sequence(options.root, k).num_frames for k in hota_parts}
            for mode in ("2d", "3d"):
                ev = evaluate(gt, tracks, frames, EvalConfig(cls=data.config.cls, mode=mode))
                other_hota[mode] = evaluate_hota(ev, gt, tracks).total.as_dict()
    deltas = {}
    if data.total is not None:
        this = data.total.as_dict()
        for key in COMPARED_CLEAR:
            if key in other_total and other_total[key] is not None:
                deltas[key] = (float(this[key]), float(other_total[key]))
    for mode, h in data.hota.items():
        if other_hota.get(mode):
            deltas[f"hota_{mode}"] = (h.hota, float(other_hota[mode]["hota"]))
    # Every row of this run, a few columns of each (the page may list fewer: .listing).
    parts = [(t.records.sequence, t.records.frame, t.records.kind, t.records.gt_id,
              t.box2d_px, t.event_id) for t in all_error_tables(data)]
    this = [np.concatenate([part[j] for part in parts]) for j in range(6)]
    o_seq = np.array([r["sequence"] for r in rows], dtype="<U16")
    o_frame = np.array([int(r["frame"]) for r in rows], np.int64)
    o_kind = np.array([r["kind"] for r in rows], dtype="<U10")
    o_gt = np.array([int(r["gt_id"]) for r in rows], np.int64)
    o_box = np.array([[float(r[k]) for k in ("x1", "y1", "x2", "y2")] for r in rows],
                     np.float64).reshape(-1, 4)
    here = tuple(this[:5])
    there = (o_seq, o_frame, o_kind, o_gt, o_box)
    introduced = this[5][~same_events(*here, *there)].astype(str)
    fixed_mask = ~same_events(*there, *here)
    fixed = [rows[i] for i in np.flatnonzero(fixed_mask)]
    return Comparison(str(other), deltas, fixed, introduced)


def models_record(options: ReportOptions, merge: PartialMerge) -> list[dict]:
    """Per model file that made the report's tracks: what made them
    (:meth:`workbench.analysis.run.RunData.model_record`), its ``sequences``, and the domain
    check over all of them pooled (:func:`tracker.model_io.check_model_domain`, of the choice
    the first of them was tracked with; per sequence in the recordings). A fleet's check pools
    its first :data:`DOMAIN_CHECK_SEQUENCES` sequences (it reads their detections and runs the
    model on them) and names them (``checked_sequences``)."""
    from tracker.costs import SequenceSensors
    from tracker.model_io import check_model_domain, choose_model, detector_of

    out = []
    for group in merge.models.values():
        names = group["sequences"]
        record = {**group["record"], "sequences": list(names)}
        if record["model_choice"] is not None and len(names) > 1:
            checked = names[:DOMAIN_CHECK_SEQUENCES]
            sequences = [Sequence(options.root, n, detections=options.dets) for n in checked]
            first = sequences[0]
            choice = choose_model(options.cls, options.model,
                                  first.detections.of_class(options.cls),
                                  SequenceSensors.from_sequence(first),
                                  detector_of(first, options.cls))
            record["domain_check"] = check_model_domain(choice, options.cls,
                                                        sequences).to_dict()
            if len(checked) < len(names):
                record["domain_check"]["checked_sequences"] = list(checked)
        out.append(record)
    return out


#: Sequences a report's domain check pools at most, per model (:func:`models_record`).
DOMAIN_CHECK_SEQUENCES = 50
