"""The binned tables of a detector's records: recall, scores, box errors, false positives.

:func:`detector_tables` summarises :class:`~workbench.analysis.detector_records.DetectionRecords`
in tables of :class:`Row` (one per bin: value, effective count, standard error), by the
labelled objects' conditions and the detections' scores; :func:`composition_weights` gives one
world's objects another's mix of distances and occlusion levels, so the tables of a generated
world answer for KITTI's objects. :mod:`workbench.analysis.detector_comparison` compares two
detectors' tables bin by bin.

Every value comes with a standard error from :func:`weighted_rate` (binomial on the effective
count) or :func:`weighted_quantile` (distribution-free, from the rank's binomial interval), the
statistics the detector's fit (:mod:`workbench.sim.detector_fit`) uses for its targets too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench.analysis.detector_records import FALSE_KINDS, DetectionRecords
from workbench.analysis.histograms import BY_NAME, Condition

#: The bins of the tables: distance, occlusion and box height as the report's conditions
#: (:mod:`workbench.analysis.histograms`), truncation as a fraction
#: (:mod:`workbench.analysis.detector_records`).
DISTANCE = BY_NAME["distance_m"]
OCCLUSION = BY_NAME["occlusion"]
HEIGHT = BY_NAME["height_px"]
TRUNCATION = Condition("truncation_fraction", "truncated fraction", (0.0, 0.05, 0.3, 0.6, 1.01),
                       ("<0.05", "0.05-0.3", "0.3-0.6", ">=0.6"))
#: Score bins of the precision table (the scores are logits; PointRCNN's released detections
#: start at -0.85).
SCORE = Condition("score", "detector score", (-1e9, 0.0, 1.0, 2.0, 4.0, 6.0, 8.0, 1e9),
                  ("<0", "0-1", "1-2", "2-4", "4-6", "6-8", ">=8"))
QUANTILES = (0.1, 0.25, 0.5, 0.75, 0.9)


@dataclass(frozen=True)
class Row:
    """One bin of one table: ``value`` measured on ``n`` items (the effective number
    ``(sum w)^2 / sum w^2`` when weighted) with standard error ``se``; NaN where ``n`` is 0."""

    table: str
    bin: str
    n: int
    value: float
    se: float


def _effective_n(w: np.ndarray) -> float:
    total = float(w.sum())
    return total * total / float((w * w).sum()) if total > 0 else 0.0


def weighted_rate(hits: np.ndarray, w: np.ndarray) -> tuple[int, float, float]:
    """Weighted share of ``hits`` with a binomial standard error on the effective count,
    floored at the one-item resolution so that an empirical 0 or 1 of a small bin does not
    claim to be exact."""
    n = _effective_n(w)
    if n <= 0:
        return 0, np.nan, np.nan
    p = float((w * hits).sum() / w.sum())
    return round(n), p, max(np.sqrt(p * (1 - p) / n), 0.5 / n)


def weighted_quantile(values: np.ndarray, w: np.ndarray, q: float) -> tuple[int, float, float]:
    """Weighted q-quantile and a distribution-free standard error: half the distance between
    the quantiles at q -/+ sqrt(q (1 - q) / n) (a binomial 68 % interval of the rank)."""
    ok = np.isfinite(values) & (w > 0)
    values, w = values[ok], w[ok]
    n = _effective_n(w)
    if n <= 0:
        return 0, np.nan, np.nan
    order = np.argsort(values, kind="stable")
    values, w = values[order], w[order]
    cum = (np.cumsum(w) - 0.5 * w) / w.sum()          # mid-point plotting positions

    def at(p: float) -> float:
        return float(np.interp(np.clip(p, 0, 1), cum, values))

    half = np.sqrt(q * (1 - q) / n)
    return round(n), at(q), (at(q + half) - at(q - half)) / 2


def _binned(name: str, condition: Condition, values: np.ndarray, data: np.ndarray,
            w: np.ndarray, stat) -> list[Row]:
    index = condition.bin_index(values)
    return [Row(name, label, *stat(data[index == k], w[index == k]))
            for k, label in enumerate(condition.bin_labels)]


@dataclass(frozen=True, eq=False)
class DetectorTables:
    """The tables of one detector: ``rows`` in a fixed order (see :func:`detector_tables`)."""

    rows: tuple[Row, ...]

    def table(self, name: str) -> list[Row]:
        return [r for r in self.rows if r.table == name]

    @property
    def names(self) -> list[str]:
        return list(dict.fromkeys(r.table for r in self.rows))

    def as_dict(self) -> dict[str, list[dict]]:
        """JSON-ready: table name -> rows as dicts (NaN as None)."""
        def clean(x):
            return None if isinstance(x, float) and not np.isfinite(x) else x

        return {name: [{"bin": r.bin, "n": r.n, "value": clean(r.value), "se": clean(r.se)}
                       for r in self.table(name)] for name in self.names}

    @classmethod
    def from_dict(cls, tables: dict[str, list[dict]]) -> DetectorTables:
        """The tables :meth:`as_dict` gave (None back to NaN)."""
        def value(x):
            return np.nan if x is None else float(x)

        return cls(tuple(Row(name, row["bin"], int(row["n"]), value(row["value"]),
                             value(row["se"])) for name, rows in tables.items() for row in rows))


#: Cells of :func:`composition_weights`: distance bins x occlusion levels 0-3.
N_CELLS = 4 * len(DISTANCE.bin_labels)


def cells_of(distance_m: np.ndarray, occlusion: np.ndarray) -> np.ndarray:
    """(N,) cell of each object for :func:`composition_weights`: its distance bin x its
    occlusion level (0-3), ``4 * bin + level``; -1 outside every distance bin."""
    d = DISTANCE.bin_index(distance_m)
    return np.where(d < len(DISTANCE.bin_labels), d * 4 + np.clip(occlusion, 0, 3), -1)


def composition_cells(records: DetectionRecords) -> np.ndarray:
    """(G,) :func:`cells_of` the records' labelled objects."""
    return cells_of(records.gt_distance_m, records.gt_occlusion)


def composition_weights(records: DetectionRecords, reference: DetectionRecords
                        ) -> tuple[np.ndarray, float]:
    """(G,) weights that give ``records``' labelled objects the ``reference``'s composition
    (direct standardisation over distance bin x occlusion level), scaled to the reference's
    labels per frame, and the share of the reference's objects in cells ``records`` has.

    A generated street is not KITTI's mix of cars: the sample world has 2.5 times KITTI's share
    of cars beyond 60 m and of largely occluded ones, so its raw recall by distance (or height,
    or score by distance) also measures that mix. Weighted, every table of the records answers
    "how would this detector do on the reference's objects" (an object in a cell the records
    lack cannot be represented: the returned coverage says how much of the reference that is).
    """
    cells = composition_cells(records)
    ref_cells = composition_cells(reference)
    ref_per_frame = np.bincount(ref_cells[ref_cells >= 0], minlength=N_CELLS) / max(
        reference.n_frames, 1)
    own = np.bincount(cells[cells >= 0], minlength=N_CELLS) / max(records.n_frames, 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        per_cell = np.where(own > 0, ref_per_frame / own, 0.0)
    w = np.where(cells >= 0, per_cell[np.maximum(cells, 0)], 0.0)
    coverage = float(ref_per_frame[own > 0].sum() / max(ref_per_frame.sum(), 1e-12))
    return w, coverage


def detector_tables(records: DetectionRecords, weights: np.ndarray | None = None
                    ) -> DetectorTables:
    """The binned tables of some records, optionally with (G,) weights of the labelled objects
    (:func:`composition_weights`; a true positive carries its object's weight, every other
    detection weight 1).

    Tables (units): ``recall_by_{distance,occlusion,truncation,height}`` (share of labelled
    objects detected; the distance, truncation and height tables count occlusion levels 0-2,
    the devkit's, since level 3 means "unknown" in KITTI and "fully hidden" in a generated
    world); ``score_{tp,false,duplicate}`` (quantiles of the scores of true positives, of all
    false positives and of duplicates); ``precision_by_score`` (share of true positives among
    the detections of a score bin, neutral and DontCare ones left out);
    ``tp_score_by_distance`` (median score, by the label's distance);
    ``centre_error_by_distance`` (median BEV centre error, m), ``centre_error_p90_by_distance``
    (its 90th percentile), ``depth_bias_by_distance`` (median signed depth error, m),
    ``size_error_by_distance`` (median mean |log ratio|), ``yaw_error_by_distance`` (median
    folded yaw error, rad), ``yaw_flip_by_distance`` (share of flipped yaws); ``per_frame``
    (false positives, duplicates, mislocalised and background detections per frame).
    """
    r = records
    w = np.ones(r.num_labels) if weights is None else np.asarray(weights, np.float64)
    rows: list[Row] = []
    detected = r.gt_detected.astype(np.float64)
    seen = r.gt_occlusion <= 2
    rows += _binned("recall_by_distance", DISTANCE, r.gt_distance_m, detected, w * seen,
                    weighted_rate)
    rows += _binned("recall_by_occlusion", OCCLUSION, r.gt_occlusion, detected, w, weighted_rate)
    rows += _binned("recall_by_truncation", TRUNCATION, r.gt_truncation, detected, w * seen,
                    weighted_rate)
    rows += _binned("recall_by_height", HEIGHT, r.gt_height_px, detected, w * seen,
                    weighted_rate)
    det_w = np.where(r.det_gt >= 0, w[np.maximum(r.det_gt, 0)], 1.0)
    for name, mask in (("score_tp", r.kind_mask("tp")), ("score_false", r.kind_mask(*FALSE_KINDS)),
                       ("score_duplicate", r.kind_mask("duplicate"))):
        rows += [Row(name, f"q{round(100 * q)}",
                     *weighted_quantile(r.det_score[mask], det_w[mask], q)) for q in QUANTILES]
    kept = ~r.kind_mask("neutral", "dontcare")
    rows += _binned("precision_by_score", SCORE, r.det_score[kept],
                    r.kind_mask("tp")[kept].astype(np.float64), det_w[kept], weighted_rate)
    found = r.gt_detected

    def median(x, wx):
        return weighted_quantile(x, wx, 0.5)

    def p90(x, wx):
        return weighted_quantile(x, wx, 0.9)

    d = r.gt_distance_m
    wf = w * found
    rows += _binned("tp_score_by_distance", DISTANCE, d, r.gt_score, wf, median)
    rows += _binned("centre_error_by_distance", DISTANCE, d, r.gt_centre_error_m, wf, median)
    rows += _binned("centre_error_p90_by_distance", DISTANCE, d, r.gt_centre_error_m, wf, p90)
    rows += _binned("depth_bias_by_distance", DISTANCE, d, r.gt_depth_error_m, wf, median)
    rows += _binned("size_error_by_distance", DISTANCE, d, r.gt_size_error, wf, median)
    rows += _binned("yaw_error_by_distance", DISTANCE, d, r.gt_yaw_error_rad, wf, median)
    rows += _binned("yaw_flip_by_distance", DISTANCE, d, r.gt_yaw_flipped.astype(float), wf,
                    weighted_rate)
    F = max(r.n_frames, 1)
    for name, kinds in (("false_positives", FALSE_KINDS), ("duplicates", ("duplicate",)),
                        ("mislocalised", ("mislocalised",)), ("background", ("background",))):
        count = int(r.kind_mask(*kinds).sum())
        # Poisson standard error of a rate per frame (at least one event's worth).
        rows.append(Row("per_frame", name, r.n_frames, count / F, max(np.sqrt(count), 1.0) / F))
    return DetectorTables(tuple(rows))
