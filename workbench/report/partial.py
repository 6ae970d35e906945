"""The report as a map-reduce: each sequence's analysis reduced to a small partial, the partials
merged into the report's data.

**Map** (:func:`reduce_sequence`, then :func:`~workbench.report.partial_files.write_partial`):
one :class:`~workbench.analysis.pipeline.SequenceAnalysis` (45-60 MB for a KITTI sequence)
becomes a :class:`SequencePartial` and is dropped. A partial holds the sequence's CLEAR MOT counts
(with its two float term arrays), its HOTA counts per alpha in 2D and 3D, its identity counts,
its histogram counts per condition, bin and kind, each oracle run's counts and error sources,
its decisions' summary (their number, the margin histogram, the :data:`FRAGILE_KEPT` correct
decisions closest to flipping), its matching-table scores, its model record, its error rows and
the boxes its gallery pictures are drawn from (its tracks and detections).

**Reduce** (:class:`PartialMerge`, :func:`merge_partials`): the partials are added one at a
time, in the report's sequence order, into running totals; only the per-sequence rows the
report prints (metrics per sequence, the error rows, the matching scores) are kept. The numbers
are those of merging whole analyses, to the bit:

- integer counts add;
- CLEAR MOT's MOTP and MODP are left-to-right float sums (:func:`tracker.metrics.clear_mot`
  uses ``np.cumsum``): the merge carries the running sum and continues it with each sequence's
  terms (:class:`CountsFold`), which is the same sequence of additions;
- HOTA counts are summed elementwise in sequence order, as
  :meth:`~tracker.metrics.hota.HotaCounts.combine` does;
- the fragile decisions are a stable top-k (ties in sequence, then row order), so each
  sequence's own top-k holds every row the merged top-k can take;
- the margin histogram is counted per sequence with the figure's bin edges.

The gallery's choice (:func:`workbench.report.gallery.choose`) spreads its picks over the whole
error table, so which rows it shows is known only after the merge: the pictures are drawn then,
from the partials of the chosen rows' sequences (their boxes; the images are read from the data
root), at most ``5 x per_group`` of them whatever the number of sequences.

Memory of the reduce: one partial at a time plus what is kept: the bounded error listing
(:mod:`.listing`), the matching parts of at most :data:`MATCHING_SEQUENCES` sequences (below),
the page's rows of metrics (:mod:`.sequence_metrics`: every sequence's metrics go to a spool
file) and a name and a frame count per sequence (``python -m benchmarks.scale``). The
matching table's pairs are scored in the map step under each run's own graph gate (the serial
report took the first run's for all: the same whenever one model tracked them all).

**The matching table's sample**: its thresholds are chosen leave-one-sequence-out over the
pooled scores, which needs every kept sequence's scores (about 64 KB a KITTI sequence). Of more
labelled sequences than ``matching_limit`` the merge keeps those whose names hash lowest
(:func:`matching_key`, a bottom-k sample: the same sequences whatever the order of the partials
or how a batch split them, and no more similar to each other than any others); the table says
how many it covers. At or below the limit it covers every sequence, as before.

**Files**: one pair per sequence, pickle-free, under a partials folder
(:mod:`workbench.report.partial_files`).
"""

from __future__ import annotations

import hashlib
import heapq
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from tracker.boxes import BoxesCam
from tracker.metrics import ClearMot, EvalConfig, MotCounts, clear_mot, evaluate
from tracker.metrics.hota import Hota, HotaCounts, evaluate_hota, hota_from_counts
from tracker.metrics.identity import (
    Identity,
    IdentityCounts,
    evaluate_identity,
    identity_from_counts,
)
from workbench.analysis.blame import ORACLE_RUNS, SOURCES, notes_of_combinations
from workbench.analysis.errors import ErrorTable
from workbench.analysis.histograms import (
    ConditionHistogram,
    ConditionValues,
    condition_histograms,
)
from workbench.analysis.margins import DECISION_LIMIT, DecisionTable
from workbench.analysis.pipeline import SequenceAnalysis
from workbench.report.listing import ErrorListing
from workbench.report.sequence_metrics import SequenceMetrics

#: The correct decisions closest to flipping that the page lists (and each partial keeps).
FRAGILE_KEPT = 25
#: Bin edges of the margin figure: 20 bins below the search bound.
MARGIN_EDGES = np.linspace(0, DECISION_LIMIT, 21)
HOTA_MODES = ("2d", "3d")
#: Sequences the report's matching table covers at most (module docstring: the sample).
MATCHING_SEQUENCES = 500


def matching_key(name: str) -> int:
    """The order of the matching table's sample: a sequence's name hashed (blake2b, 64 bits)."""
    return int.from_bytes(hashlib.blake2b(name.encode(), digest_size=8).digest(), "big")


def margin_counts(margins: np.ndarray) -> np.ndarray:
    """(20,) int64 margins per bin of :data:`MARGIN_EDGES` (those below the bound; inf and
    NaN are not counted)."""
    margins = np.asarray(margins, np.float64)
    return np.histogram(margins[margins < MARGIN_EDGES[-1]], MARGIN_EDGES)[0].astype(np.int64)


# ------------------------------------------------------------------------------ pieces
class CountsFold:
    """:class:`~tracker.metrics.MotCounts` of several sequences added one at a time, exactly as
    :meth:`MotCounts.combine` of all of them: integer fields summed, and of each term array
    only its running left-to-right sum (what :func:`~tracker.metrics.clear_mot` takes of it)."""

    def __init__(self) -> None:
        self.n = 0
        self._ints: dict[str, int] = {f.name: 0 for f in fields(MotCounts)
                                      if not f.name.endswith("_terms")}
        self._sums: dict[str, float | None] = {"motp_terms": None, "modp_terms": None}

    def add(self, counts: MotCounts) -> None:
        self.n += 1
        for name in self._ints:
            self._ints[name] += int(getattr(counts, name))
        for name, running in self._sums.items():
            terms = getattr(counts, name)
            if len(terms):
                start = np.zeros(0) if running is None else np.array([running])
                self._sums[name] = float(np.cumsum(np.concatenate([start, terms]))[-1])

    def counts(self) -> MotCounts:
        """The combined counts (each term array is its sum, one element, or empty)."""
        terms = {k: np.zeros(0) if v is None else np.array([v]) for k, v in self._sums.items()}
        return MotCounts(**self._ints, **terms)


@dataclass(frozen=True, eq=False)
class FragileDecisions:
    """K correct decisions with a finite margin, smallest margin first (ties: sequence order,
    then row order): what the page's 'correct but fragile' table shows of each.

    sequence: (K,) str; frame, src, dst, src_gt, dst_gt (the GT id each end's detection shows,
    -1 for none): (K,) int64; kind: (K,) ``det`` or ``link``; chosen: (K,) bool; margin,
    reduced_cost: (K,) float64.
    """

    sequence: np.ndarray
    frame: np.ndarray
    kind: np.ndarray
    chosen: np.ndarray
    src: np.ndarray
    dst: np.ndarray
    src_gt: np.ndarray
    dst_gt: np.ndarray
    margin: np.ndarray
    reduced_cost: np.ndarray

    def __len__(self) -> int:
        return len(self.margin)

    @classmethod
    def of_table(cls, table: DecisionTable, detection_gt_id: np.ndarray,
                 k: int = FRAGILE_KEPT) -> FragileDecisions:
        """The ``k`` most fragile correct decisions of one sequence's table."""
        rows = np.flatnonzero(table.correct & np.isfinite(table.margin))
        rows = rows[np.argsort(table.margin[rows], kind="stable")[:k]]
        return cls(np.full(len(rows), table.sequence), table.frame[rows], table.kind[rows],
                   table.chosen[rows], table.src[rows], table.dst[rows],
                   detection_gt_id[table.src[rows]], detection_gt_id[table.dst[rows]],
                   table.margin[rows], table.reduced_cost[rows])

    @classmethod
    def merge(cls, parts: list[FragileDecisions], k: int = FRAGILE_KEPT) -> FragileDecisions:
        """The ``k`` most fragile of ``parts`` (given in sequence order)."""
        both = {f.name: np.concatenate([getattr(p, f.name) for p in parts])
                for f in fields(cls)}
        keep = np.argsort(both["margin"], kind="stable")[:k]
        return cls(**{name: v[keep] for name, v in both.items()})


@dataclass(frozen=True, eq=False)
class DecisionSummary:
    """What the report shows of the decisions of all sequences: their ``count``, the margin
    histogram of the correct and the wrong ones (:func:`margin_counts`) and the
    :class:`FragileDecisions`."""

    count: int
    correct_counts: np.ndarray
    wrong_counts: np.ndarray
    fragile: FragileDecisions

    @classmethod
    def of_table(cls, table: DecisionTable, detection_gt_id: np.ndarray) -> DecisionSummary:
        correct = table.correct
        return cls(len(table), margin_counts(table.margin[correct]),
                   margin_counts(table.margin[~correct]),
                   FragileDecisions.of_table(table, detection_gt_id))

    def __add__(self, other: DecisionSummary) -> DecisionSummary:
        return DecisionSummary(self.count + other.count,
                               self.correct_counts + other.correct_counts,
                               self.wrong_counts + other.wrong_counts,
                               FragileDecisions.merge([self.fragile, other.fragile]))


@dataclass(frozen=True, eq=False)
class MatchingPart:
    """One sequence's part of the matching table (:func:`tracker.learn.matching.sequence_scores`):
    ``scores`` method -> (P,), ``positive`` (P,), ``true_detections``, ``has_images``; and what
    the notes need: ``learned`` (the run's model has a match net), ``trained_on`` (its
    training sequences)."""

    scores: dict[str, np.ndarray]
    positive: np.ndarray
    true_detections: int
    has_images: bool
    learned: bool
    trained_on: list[str]


# ------------------------------------------------------------------------------ the partial
@dataclass(frozen=True, eq=False)
class SequencePartial:
    """One sequence's share of the report (module docstring).

    name, num_frames; missing: the sensors it lacks; counts: CLEAR MOT counts in the report's
    mode (None without labels of the class); hota: mode -> :class:`HotaCounts` (empty without
    labels); identity: counts in the report's mode; histograms: this sequence's tables;
    oracles: oracle run (and ``none``) -> its counts, None without blame; sources: oracle run ->
    errors by source; baseline_reproduced; decisions: the summary (None without margins);
    matching: its part of the matching table (None: not computed); model: the run's model record
    (:meth:`~workbench.analysis.run.RunData.model_record`); timings_s: the analysis' wall time
    per step; errors: its error table; tracks, detections: the boxes of its gallery pictures.
    """

    name: str
    num_frames: int
    missing: list[str]
    counts: MotCounts | None
    hota: dict[str, HotaCounts]
    identity: IdentityCounts | None
    histograms: list[ConditionHistogram]
    oracles: dict[str, MotCounts] | None
    sources: dict[str, dict[str, int]]
    baseline_reproduced: bool | None
    decisions: DecisionSummary | None
    matching: MatchingPart | None
    model: dict
    timings_s: dict[str, float]
    errors: ErrorTable
    tracks: BoxesCam
    detections: BoxesCam


def reduce_sequence(analysis: SequenceAnalysis, config: EvalConfig | None,
                    matching_inputs: tuple[Path, int | None] | None = None) -> SequencePartial:
    """The partial of one analysed sequence (``config``: the report's evaluation, None without
    labels of the class). ``matching_inputs``: (detections folder, crop size or None) to score
    its matching-table pairs, None to skip them (no detections folder)."""
    run, seq = analysis.run, analysis.run.sequence
    ev = analysis.evaluation
    counts = next(iter(ev.counts.values())) if ev is not None else None
    hota, identity = {}, None
    if ev is not None:
        gt, tracks = {seq.name: seq.gt}, {seq.name: run.tracks}
        for mode in HOTA_MODES:
            evaluation = evaluate(gt, tracks, {seq.name: seq.num_frames},
                                  EvalConfig(cls=config.cls, mode=mode))
            hota[mode] = evaluate_hota(evaluation, gt, tracks).counts[seq.name]
            if mode == config.mode:
                identity = evaluate_identity(evaluation, gt, tracks).counts[seq.name]
    errors = analysis.errors
    histograms = condition_histograms(analysis.detections, analysis.link_dst,
                                      analysis.link_wrong, errors.conditions,
                                      errors.records.kind, errors.error)
    b = analysis.blame
    oracles = None if b is None else {
        name: next(iter(b.evaluations[name].counts.values())) for name in ("none", *ORACLE_RUNS)}
    decisions = None if analysis.decisions is None else \
        DecisionSummary.of_table(analysis.decisions, run.detection_gt_id)
    matching = None
    if ev is not None and matching_inputs is not None:
        matching = _matching_part(analysis, *matching_inputs)
    return SequencePartial(
        seq.name, seq.num_frames, sorted(k for k, v in seq.sensors.items() if not v), counts,
        hota, identity, histograms, oracles, dict(b.sources) if b is not None else {},
        b.baseline_reproduced if b is not None else None, decisions, matching,
        run.model_record(), dict(analysis.timings_s), errors, run.tracks, run.detections)


def _matching_part(analysis: SequenceAnalysis, dets: Path, crop_px: int | None
                   ) -> MatchingPart:
    from tracker.classes import tracked_class
    from tracker.config import TrackerConfig
    from tracker.costs.learned import LearnedCostModel
    from tracker.learn.data import first_pass_velocity, load_sequences
    from tracker.learn.matching import sequence_scores, true_detections

    run = analysis.run
    model = run.model
    learned = isinstance(model, LearnedCostModel)
    trained_on = list(model.notes.get("trained_on", [])) if learned else []
    known = tracked_class(run.cls)
    if not np.isin(run.sequence.gt.cls, (known.name, *known.neutral)).any():
        # No object of the class: no true detection, no pair (the learning data refuses it).
        return MatchingPart({}, np.zeros(0, bool), 0,
                            crop_px is not None and run.sequence.sensors["image_02"], learned,
                            trained_on)
    # Only the inputs the match net reads (the shipped KITTI model: geometry alone; the
    # classic affinities need boxes and crops): the grids cost ~0.1 s a sequence.
    branches = set(model.config.branches) if learned else set()
    [seq] = load_sequences(run.sequence.root, dets, [run.sequence.name], run.cls, crop_px,
                           bev="bev" in branches, frontal="frontal" in branches,
                           context=learned and model.config.det_context)
    # Saved results carry no settings: the defaults then, for the gate and the first pass.
    config = run.config if run.config is not None else TrackerConfig(cls=run.cls)
    gate = config.graph

    def net_scores(s, pairs) -> np.ndarray:
        if len(pairs) == 0:
            return np.zeros(0)
        return model.link_theta(pairs.detections, pairs.links).astype(np.float64)

    # The match net on the velocities the run's final pass gave it (its first pass's).
    velocity = first_pass_velocity(seq, model, config) if learned else None
    scores, positive = sequence_scores(seq, gate, net_scores if learned else None,
                                       bev="bev" in branches, velocity=velocity)
    return MatchingPart(scores, positive, true_detections(seq), seq.has_images, learned,
                        trained_on)


@dataclass
class PartialMerge:
    """Running totals of the partials added so far (in the report's sequence order)."""

    config: EvalConfig | None
    matching_limit: int = MATCHING_SEQUENCES
    num_frames: dict[str, int] = field(default_factory=dict)
    missing: set[str] = field(default_factory=set)
    clear: CountsFold = field(default_factory=CountsFold)
    #: Every sequence's metrics, spooled; the page's rows kept (:mod:`.sequence_metrics`).
    sequences: SequenceMetrics = field(default_factory=SequenceMetrics)
    hota: dict[str, HotaCounts] = field(default_factory=dict)
    identity: IdentityCounts = field(default_factory=lambda: IdentityCounts(0, 0, 0))
    n_identity: int = 0
    histograms: list[ConditionHistogram] | None = None
    oracles: dict[str, CountsFold] = field(default_factory=dict)
    sources: dict[str, dict[str, int]] = field(default_factory=dict)
    n_blames: int = 0
    reproduced: list[bool] = field(default_factory=list)
    decisions: DecisionSummary | None = None
    #: The matching parts kept (the sample): a heap of (-key, order, name, part).
    _matching: list = field(default_factory=list)
    #: Labelled sequences with a matching part, kept or not.
    matching_offered: int = 0
    models: dict[str | None, dict] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)
    listing: ErrorListing = field(default_factory=ErrorListing)

    def add(self, p: SequencePartial) -> None:
        self.num_frames[p.name] = p.num_frames
        self.missing.update(p.missing)
        for mode, h in p.hota.items():
            running = self.hota.get(mode, HotaCounts.zeros())
            self.hota[mode] = HotaCounts(**{f.name: getattr(running, f.name) + getattr(h, f.name)
                                            for f in fields(HotaCounts)})
        if p.identity is not None:
            self.identity = IdentityCounts.combine([self.identity, p.identity])
            self.n_identity += 1
        if p.counts is not None:
            self.clear.add(p.counts)
            self.sequences.add(p.name, clear_mot(p.counts),
                               {mode: hota_from_counts(h) for mode, h in p.hota.items()},
                               identity_from_counts(p.identity) if p.identity is not None
                               else None)
        self.histograms = p.histograms if self.histograms is None else [
            _sum_histograms(a, b) for a, b in zip(self.histograms, p.histograms, strict=True)]
        if p.oracles is not None:
            self.n_blames += 1
            for name, counts in p.oracles.items():
                self.oracles.setdefault(name, CountsFold()).add(counts)
            for name, by_source in p.sources.items():
                total = self.sources.setdefault(name, dict.fromkeys(SOURCES, 0))
                for k in SOURCES:
                    total[k] += by_source.get(k, 0)
            self.reproduced.append(bool(p.baseline_reproduced))
        if p.decisions is not None:
            self.decisions = p.decisions if self.decisions is None else self.decisions + \
                p.decisions
        if p.matching is not None:
            self._keep_matching(p.name, p.matching)
        group = self.models.setdefault(p.model["model_path"], {"record": p.model,
                                                               "sequences": []})
        group["sequences"].append(p.name)
        for key, value in p.timings_s.items():
            self.timings_s[key] = self.timings_s.get(key, 0.0) + value
        self.listing.add(p.errors)

    def _keep_matching(self, name: str, part: MatchingPart) -> None:
        """Keep ``part`` if its name is among the ``matching_limit`` lowest keys so far (0 or
        less: no limit)."""
        # heapq keeps the smallest first: the negated key puts the sample's largest on top.
        item = (-matching_key(name), self.matching_offered, name, part)
        self.matching_offered += 1
        if self.matching_limit <= 0 or len(self._matching) < self.matching_limit:
            heapq.heappush(self._matching, item)
        elif self._matching and item[0] > self._matching[0][0]:
            heapq.heapreplace(self._matching, item)

    # --- what the report reads
    @property
    def matching(self) -> dict[str, MatchingPart]:
        """The kept matching parts, name -> part, in the report's sequence order."""
        return {name: part for _, _, name, part in sorted(self._matching,
                                                           key=lambda item: item[1])}

    @property
    def n_evaluated(self) -> int:
        return len(self.sequences)

    def total(self) -> ClearMot | None:
        return clear_mot(self.clear.counts()) if self.n_evaluated else None

    def hota_totals(self) -> dict[str, Hota]:
        """HOTA of all sequences per mode (their per-sequence metrics: :attr:`sequences`)."""
        return {mode: hota_from_counts(self.hota[mode])
                for mode in HOTA_MODES if mode in self.hota and self.n_evaluated}

    def identity_total(self) -> Identity | None:
        return identity_from_counts(self.identity) if self.n_identity else None

    def oracle_mota(self) -> dict[str, float]:
        """MOTA per oracle run, when every evaluated sequence has blame (else none)."""
        if not (self.n_blames and self.n_blames == self.n_evaluated):
            return {}
        return {name: clear_mot(fold.counts()).mota for name, fold in self.oracles.items()}

    def oracle_notes(self) -> list[str]:
        mota = self.oracle_mota()
        return notes_of_combinations(mota, {n: self.sources.get(n, dict.fromkeys(SOURCES, 0))
                                            for n in mota}) if mota else []

    def error_table(self) -> tuple[ErrorTable, np.ndarray, np.ndarray]:
        """The listed error rows, their row numbers in errors.csv and their error boxes
        (:mod:`.listing`; below its bound, every sequence's rows)."""
        return self.listing.table()


def _sum_histograms(a: ConditionHistogram, b: ConditionHistogram) -> ConditionHistogram:
    return ConditionHistogram(a.condition, a.detections + b.detections, a.links + b.links,
                              a.link_errors + b.link_errors,
                              {k: v + b.errors[k] for k, v in a.errors.items()},
                              {k: v + b.codes[k] for k, v in a.codes.items()})


def empty_histograms() -> list[ConditionHistogram]:
    """The tables of no sequence (a report of zero partials)."""
    nothing = ConditionValues.concatenate([])
    return condition_histograms(nothing, np.zeros(0, np.int64), np.zeros(0, bool), nothing,
                                np.zeros(0, str), np.zeros(0, str))
