"""What a model was trained on, and whether a run's detections fit it (the domain check).

A model file records its training detections (:class:`TrainingData`, written by
``tracker.train`` and ``tracker.fit``): the data root's name, the detector (the detections
folder ``detections/DETECTOR/CLASS``, :func:`detector_name`), the class, how many sequences and
detections, the quantiles of their scores at :data:`SCORE_PROBABILITIES` and the range
(:data:`RANGE_QUANTILES`) of the features the cost models read (:data:`CHECKED_FEATURES`, from
:func:`tracker.features.detection_features`).

**The check** (:func:`check_domain`), on the detections of a run (all its sequences pooled):

1. ``score_ks``: the Kolmogorov-Smirnov distance between the detections' scores and the
   training scores' distribution (the piecewise-linear CDF through the recorded quantiles):
   max over x of |F_run(x) - F_train(x)|, in [0, 1]. Fails above :data:`SCORE_KS_MAX`.
2. ``outside``: per checked feature, the share of detections outside its training range; the
   largest share fails above :data:`OUTSIDE_MAX` (about 1 % per feature lies outside by
   construction of the 0.5 / 99.5 % range).
3. ``theta_rank``: the rank (Spearman) correlation of the model's theta_det with the score. A
   model that read the detector's scores as its training detector's meant them follows the
   score; fails below :data:`THETA_RANK_MIN`, or, where the record holds the model's own rank
   on its training detections (``TrainingData.theta_rank``, written by ``tracker.train``),
   below :data:`THETA_RANK_FRACTION` of it when that is lower: a model whose detection net
   reads other sensors (BEV occupancy) follows the score less on its own data too (the sample
   world's model: 0.57 on its training world, 0.37 on sample 0000 alone).

Thresholds, measured (KITTI train split, PointRCNN Car, the shipped models; the calibrated
sample world, ``sample_data/``). KITTI pooled: KS 0.005, outside 1.0 %, rank 0.83 (learned) /
1.00 (spatial); per KITTI sequence KS 0.04-0.27, outside <= 2.4 %, rank 0.69-0.87, except 0017
(296 detections, none scoring above 4: KS 0.59, rank 0.35), which fails alone. The sample's
three sequences pooled: KS 0.030, outside 2.3 %, rank 0.76 (learned); each sequence KS
0.11-0.15, outside <= 2.8 %, rank 0.70-0.76: it fits. KITTI's scores transformed: x0.5 KS 0.38
(rank 0.46), -3 KS 0.35 / outside 36 %, +3 KS 0.35 / outside 14 %, x2 KS 0.37 / outside 45 %,
a probability (sigmoid) KS 0.75 / rank -0.33: each fails; 0.8 x + 1 (KS 0.18) passes, a change
the model still reads about right. A spatial model fitted on a small generated world (2 x 30
frames, the calibrated detector) passes on KITTI (KS 0.07, outside 4.3 %): the calibration made
the two detectors alike in these statistics.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tracker.boxes import BoxesCam
from tracker.costs import CostContext, CostModel, SequenceSensors
from tracker.errors import ConfigError, check_keys
from tracker.features import DET_FEATURE_NAMES, detection_features
from tracker.graph import DetectionGraph

#: Probabilities of the recorded score quantiles (every percentile).
SCORE_PROBABILITIES = np.linspace(0.0, 1.0, 101)
#: A feature's training range: these quantiles of its training values.
RANGE_QUANTILES = (0.005, 0.995)
#: The detection features whose training range is recorded and checked.
CHECKED_FEATURES = ("score", "log_height_px", "range_10m")
SCORE_KS_MAX = 0.3
OUTSIDE_MAX = 0.10
THETA_RANK_MIN = 0.5
#: With a recorded training rank r the rank test's bound is min(THETA_RANK_MIN, this x r).
THETA_RANK_FRACTION = 0.6


def detector_name(dets_dir: str | Path, cls: str) -> str:
    """The detector of a detections folder: ``.../detections/pointrcnn/Car`` -> ``pointrcnn``
    (a folder named as the class is one class of its parent's detector), else the folder's
    own name (``my_dets`` -> ``my_dets``)."""
    folder = Path(dets_dir).resolve()
    return folder.parent.name if folder.name.lower() == cls.lower() else folder.name


def checked_features(boxes: BoxesCam) -> np.ndarray:
    """(N, F) the :data:`CHECKED_FEATURES` columns of :func:`detection_features`."""
    columns = [DET_FEATURE_NAMES.index(name) for name in CHECKED_FEATURES]
    return detection_features(boxes)[:, columns]


@dataclass(frozen=True)
class TrainingData:
    """The detections a model was trained on (module docstring).

    data:            name of the data root (``kitti``, ``rendered``).
    detector:        :func:`detector_name` of the detections folder (``pointrcnn``, ``sim``).
    cls:             the class, KITTI spelling.
    sequences:       training sequences.
    detections:      training detections of the class.
    score_quantiles: (101,) non-decreasing scores at :data:`SCORE_PROBABILITIES`.
    feature_ranges:  {feature of :data:`CHECKED_FEATURES`: (low, high)} at
                     :data:`RANGE_QUANTILES`.
    theta_rank:      the model's rank correlation of theta_det with the score on these
                     detections (None: not recorded; the rank test then uses
                     :data:`THETA_RANK_MIN`).
    """

    data: str
    detector: str
    cls: str
    sequences: int
    detections: int
    score_quantiles: tuple[float, ...]
    feature_ranges: dict[str, tuple[float, float]] = field(hash=False)
    theta_rank: float | None = None

    def __post_init__(self) -> None:
        q = np.asarray(self.score_quantiles, np.float64)
        if q.shape != SCORE_PROBABILITIES.shape or not np.isfinite(q).all() \
                or np.any(np.diff(q) < 0):
            raise ConfigError(f"training_data.score_quantiles must be "
                              f"{len(SCORE_PROBABILITIES)} finite non-decreasing numbers")
        if set(self.feature_ranges) != set(CHECKED_FEATURES):
            raise ConfigError(f"training_data.feature_ranges must name "
                              f"{', '.join(CHECKED_FEATURES)}")
        for name, (lo, hi) in self.feature_ranges.items():
            if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
                raise ConfigError(f"training_data.feature_ranges.{name} must be finite, low "
                                  f"<= high")
        if self.theta_rank is not None and not (isinstance(self.theta_rank, float)
                                                and -1.0 <= self.theta_rank <= 1.0):
            raise ConfigError("training_data.theta_rank must be a number in [-1, 1]")

    @property
    def rank_bound(self) -> float:
        """The rank test's bound for this model (module docstring, test 3)."""
        if self.theta_rank is None:
            return THETA_RANK_MIN
        return min(THETA_RANK_MIN, THETA_RANK_FRACTION * self.theta_rank)

    @classmethod
    def of(cls, detections: BoxesCam, data_root: str | Path, dets_dir: str | Path,
           class_name: str, sequences: int) -> TrainingData:
        """The record of ``detections`` (every training detection of the class, pooled over
        the ``sequences`` training sequences of ``data_root``, read from ``dets_dir``)."""
        if len(detections) == 0:
            raise ValueError("no training detections to describe")
        features = checked_features(detections)
        lo, hi = np.quantile(features, RANGE_QUANTILES, axis=0)
        return cls(data=Path(data_root).resolve().name, detector=detector_name(dets_dir,
                                                                               class_name),
                   cls=class_name, sequences=sequences, detections=len(detections),
                   score_quantiles=tuple(float(v) for v in np.quantile(detections.score,
                                                                       SCORE_PROBABILITIES)),
                   feature_ranges={n: (float(a), float(b))
                                   for n, a, b in zip(CHECKED_FEATURES, lo, hi, strict=True)})

    @classmethod
    def of_sequences(cls, sequences: Sequence[Any], class_name: str) -> TrainingData:
        """The record of labelled training sequences (:class:`tracker.learn.data.
        LabelledSequence`: their class-filtered detections, data root and detections
        folder; all of one root and folder)."""
        first = sequences[0]
        return cls.of(BoxesCam.concatenate([s.detections for s in sequences]), first.root,
                      first.dets_dir, class_name, len(sequences))

    def describe(self) -> str:
        """``"pointrcnn Car detections of kitti: 10 sequences, 28,022 detections"``."""
        return (f"{self.detector} {self.cls} detections of {self.data}: {self.sequences} "
                f"sequences, {self.detections:,} detections")

    def to_dict(self) -> dict[str, Any]:
        out = {"data": self.data, "detector": self.detector, "cls": self.cls,
               "sequences": self.sequences, "detections": self.detections,
               "score_quantiles": list(self.score_quantiles),
               "feature_ranges": {k: list(v) for k, v in self.feature_ranges.items()}}
        if self.theta_rank is not None:
            out["theta_rank"] = self.theta_rank
        return out

    @classmethod
    def from_dict(cls, data: Any) -> TrainingData:
        """From :meth:`to_dict`'s form; ConfigError naming what is wrong."""
        values = check_keys("training_data", data, {"data", "detector", "cls", "sequences",
                                                    "detections", "score_quantiles",
                                                    "feature_ranges", "theta_rank"})
        try:
            ranges = {k: (float(v[0]), float(v[1])) for k, v in
                      dict(values["feature_ranges"]).items()}
            return cls(str(values["data"]), str(values["detector"]), str(values["cls"]),
                       int(values["sequences"]), int(values["detections"]),
                       tuple(float(v) for v in values["score_quantiles"]), ranges,
                       None if values.get("theta_rank") is None
                       else float(values["theta_rank"]))
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            if isinstance(exc, ConfigError):
                raise
            raise ConfigError(f"training_data: {exc!r}") from None


@dataclass(frozen=True)
class DomainCheck:
    """The statistics of :func:`check_domain` and what failed (module docstring).

    model:      the model's name (its file name, or a description).
    training:   its :class:`TrainingData` (None: not recorded; only the rank is checked).
    detector:   the run's detector (:func:`detector_name`), or None.
    detections: detections checked.
    score_ks:   KS distance of the scores (None without a record or detections).
    outside:    {feature: share outside its training range} (empty without a record).
    theta_rank: Spearman correlation of theta_det with the score (None with fewer than 3
                detections or constant scores).
    """

    model: str
    training: TrainingData | None
    detector: str | None
    detections: int
    score_ks: float | None
    outside: dict[str, float]
    theta_rank: float | None

    @property
    def failures(self) -> list[str]:
        """The failed tests, in words (empty: the detections fit the model)."""
        out = []
        if self.score_ks is not None and self.score_ks > SCORE_KS_MAX:
            out.append(f"their scores are distributed otherwise (KS distance {self.score_ks:.2f}"
                       f" > {SCORE_KS_MAX:g})")
        if self.outside:
            name, share = max(self.outside.items(), key=lambda kv: kv[1])
            if share > OUTSIDE_MAX:
                out.append(f"{100 * share:.0f} % of their {name} lie outside its training "
                           f"range (> {100 * OUTSIDE_MAX:g} %)")
        bound = self.rank_bound
        if self.theta_rank is not None and self.theta_rank < bound:
            out.append(f"its theta_det follows their score with rank correlation "
                       f"{self.theta_rank:.2f} (< {bound:.2g})")
        return out

    @property
    def rank_bound(self) -> float:
        """The rank test's bound: the training record's (:attr:`TrainingData.rank_bound`),
        else :data:`THETA_RANK_MIN`."""
        return self.training.rank_bound if self.training is not None else THETA_RANK_MIN

    @property
    def fits(self) -> bool:
        return not self.failures

    def warning(self) -> str | None:
        """The one line a command prints when the detections do not fit, else None."""
        if self.fits:
            return None
        trained = self.training.describe() if self.training is not None else \
            "detections it does not record"
        these = f"{self.detector} " if self.detector else ""
        return (f"warning: model {self.model} was trained on {trained}; these detections "
                f"({these}{self.detections:,}) do not fit it: {'; '.join(self.failures)} "
                f"(--model chooses another)")

    def statistics(self) -> str:
        """The statistics in one short line, for a headline or a recording."""
        parts = [f"{self.detections:,} detections"]
        if self.score_ks is not None:
            parts.append(f"score KS {self.score_ks:.3f}")
        if self.outside:
            name, share = max(self.outside.items(), key=lambda kv: kv[1])
            parts.append(f"outside range {100 * share:.1f} % ({name})")
        if self.theta_rank is not None:
            parts.append(f"theta_det rank correlation {self.theta_rank:.2f}")
        return ", ".join(parts)

    def to_dict(self) -> dict[str, Any]:
        return {"model": self.model, "detector": self.detector, "detections": self.detections,
                "score_ks": self.score_ks, "outside": dict(self.outside),
                "theta_rank": self.theta_rank, "fits": self.fits,
                "failures": self.failures, "warning": self.warning(),
                "thresholds": {"score_ks_max": SCORE_KS_MAX, "outside_max": OUTSIDE_MAX,
                               "theta_rank_min": self.rank_bound},
                "training_data": self.training.to_dict() if self.training else None}


def score_ks_distance(scores: np.ndarray, quantiles: np.ndarray) -> float:
    """KS distance in [0, 1], sup over x of |F_run(x) - F_train(x)|, between (N,) scores and the
    distribution whose quantiles at :data:`SCORE_PROBABILITIES` are ``quantiles``: its CDF is
    linear between distinct quantiles, 0 below the first and 1 above the last, and jumps at a
    repeated one (an atom: many detections at a detector's threshold score). Exact for that
    CDF: both CDFs are compared just before and at every distinct score."""
    values, counts = np.unique(np.asarray(scores, np.float64), return_counts=True)
    if len(values) == 0:
        return 0.0
    q = np.asarray(quantiles, np.float64)
    qu, first = np.unique(q, return_index=True)
    last = len(q) - 1 - np.unique(q[::-1], return_index=True)[1]
    low, high = SCORE_PROBABILITIES[first], SCORE_PROBABILITIES[last]   # at each distinct q
    k = np.searchsorted(qu, values, side="right") - 1           # largest qu <= value
    at = (k >= 0) & (qu[np.maximum(k, 0)] == values)
    inner = (k >= 0) & (k < len(qu) - 1) & ~at
    cdf = np.where(k >= len(qu) - 1, 1.0, 0.0)
    cdf[at] = high[k[at]]
    kk = k[inner]
    t = (values[inner] - qu[kk]) / (qu[kk + 1] - qu[kk])
    cdf[inner] = high[kk] + t * (low[kk + 1] - high[kk])
    left = cdf.copy()                                           # F_train just below the value
    left[at] = low[k[at]]
    ecdf = np.cumsum(counts) / counts.sum()                     # F_run at the value
    return float(max(np.max(np.abs(ecdf - cdf)),
                     np.max(np.abs(ecdf - counts / counts.sum() - left))))


def rank_correlation(a: np.ndarray, b: np.ndarray) -> float | None:
    """Spearman correlation of (N,) a and b (average ranks of ties); None when N < 3 or one of
    them is constant."""
    if len(a) < 3:
        return None
    ra, rb = _average_ranks(a), _average_ranks(b)
    ra, rb = ra - ra.mean(), rb - rb.mean()
    norm = np.sqrt((ra * ra).sum() * (rb * rb).sum())
    return float((ra * rb).sum() / norm) if norm > 0 else None


def _average_ranks(x: np.ndarray) -> np.ndarray:
    values, inverse, counts = np.unique(np.asarray(x, np.float64), return_inverse=True,
                                        return_counts=True)
    first = np.cumsum(counts) - counts
    return (first + (counts - 1) / 2.0)[inverse.reshape(-1)]


def detection_sample(model: CostModel, tables: Iterable[tuple[BoxesCam, SequenceSensors | None]]
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(scores (N,), features (N, F) of :func:`checked_features`, theta_det (N,) of ``model``)
    pooled over ``tables``: per sequence its frame-sorted detections of the class and its
    sensors (None: boxes only). theta_det is the model's on the detections alone (a graph
    without links: the detection terms do not depend on the links)."""
    parts = []
    for boxes, sensors in tables:
        if len(boxes) == 0:
            continue
        none = np.zeros(0, np.int64)
        graph = DetectionGraph(boxes, boxes, -1, none, none, none)
        theta = model.costs(graph, CostContext(sensors=sensors)).theta_det
        parts.append((np.asarray(boxes.score, np.float64), checked_features(boxes),
                      np.asarray(theta, np.float64)))
    if not parts:
        return np.zeros(0), np.zeros((0, len(CHECKED_FEATURES))), np.zeros(0)
    return tuple(np.concatenate([p[i] for p in parts]) for i in range(3))


def check_domain(model_name: str, training: TrainingData | None, detector: str | None,
                 scores: np.ndarray, features: np.ndarray, theta_det: np.ndarray
                 ) -> DomainCheck:
    """The check of the module docstring on a run's pooled detections
    (:func:`detection_sample`: (N,) scores, (N, F) features, (N,) theta_det of the model)."""
    n = len(scores)
    score_ks, outside = None, {}
    if training is not None and n:
        score_ks = score_ks_distance(scores, np.asarray(training.score_quantiles))
        for i, name in enumerate(CHECKED_FEATURES):
            lo, hi = training.feature_ranges[name]
            outside[name] = float(np.mean((features[:, i] < lo) | (features[:, i] > hi)))
    return DomainCheck(model_name, training, detector, n, score_ks, outside,
                       rank_correlation(theta_det, scores))
