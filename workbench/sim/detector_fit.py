"""Fit the simulated detector (:mod:`workbench.sim.detector`) to a real detector's behaviour.

The world and the records come from :mod:`workbench.sim.calibration` (a generated world's
sequences with their conditions, the detector redrawn on them, the records of both sides).

The fit (:func:`fit_detector`) runs in stages on the daytime sequences of a generated world,
each stage on the reference's tables computed by the same measurement, with the generated
objects as the design (every prediction is made for the generated objects' own conditions and
compared cell by cell with the reference's objects of the same distance bin and occlusion
level, so the fit does not depend on how the two worlds mix their objects):

1. detection probability (base, far, farther, occlusion, occlusion_power, truncation): the
   expected recall of each cell (mean P(detect), smooth in the parameters) against the
   reference's recall by distance x occlusion, by truncation and by box height x occlusion;
2. score (score_*): weighted (by P(detect)) quantiles 10, 50, 90 of the true detections'
   scores per distance x occlusion cell, from stratified draws of the truncated normal;
3. box noise: median and 90th percentile of the BEV centre error, median size and yaw errors
   per cell, the flip rate per distance bin, from fixed normal draws (common random numbers);
4. false positives and duplicates: the reference's background detections per frame, a Weibull
   fitted to their score quantiles, the range of the ground band that gives their distance
   quantiles, and its duplicates per true positive;
5. the false-positive rate once more, scaled by one redrawing of the world (false boxes that
   fall on labelled objects or outside the image are dropped).

Weighted least squares throughout: each cell's squared difference over the sum of both sides'
squared standard errors and a floor (so a huge reference cell does not demand more than the
model can give). Where the world has fewer than 10 objects of a reference cell (no cyclist
beyond 30 m in the generated streets), the reference's own objects of that cell stand in
(:meth:`Design.for_fit`); classes with few reference objects fit fewer parameters
(:data:`SPARSE_FIXED`). Every stage starts from the detector's current parameters, so a rerun
on the same world gives them back to about three significant digits. Reproduce with::

    python -m workbench.generate --out /tmp/calib --seqs 6 --frames 100 --seed 11
    python -m workbench.sim.fit_detector --world /tmp/calib --kitti ../shared/kitti
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from tracker.classes import tracked_class
from workbench.analysis.detector_records import DetectionRecords
from workbench.analysis.detector_tables import (
    HEIGHT,
    N_CELLS,
    TRUNCATION,
    cells_of,
    composition_cells,
    weighted_quantile,
    weighted_rate,
)
from workbench.sim import detector
from workbench.sim.calibration import WorldSequence, load_world, measure_kitti, measure_world
from workbench.sim.detector import ClassModel, DetectorConfig


@dataclass(frozen=True, eq=False)
class Design:
    """The objects of one class (``class_name``) the fit predicts for, the generated world's
    and stand-ins (:meth:`for_fit`): (N,) distance (m), occluded fraction, occlusion level,
    truncation fraction, LIDAR points, darkness, box height (px)."""

    distance_m: np.ndarray
    occluded_fraction: np.ndarray
    occlusion: np.ndarray
    truncation: np.ndarray
    lidar_points: np.ndarray
    dark: np.ndarray
    height_px: np.ndarray
    class_name: str

    @classmethod
    def from_world(cls, seqs: Sequence[WorldSequence], name: str) -> Design:
        keep = [s.objects.cls == name for s in seqs]

        def cat(get) -> np.ndarray:
            return np.concatenate([get(s)[k] for s, k in zip(seqs, keep, strict=True)])

        return cls(cat(lambda s: s.objects.distance_m),
                   cat(lambda s: np.nan_to_num(s.truth["occluded_fraction"], nan=1.0)),
                   cat(lambda s: s.truth["occlusion"]), cat(lambda s: s.objects.truncation),
                   cat(lambda s: s.truth["lidar_points"].astype(float)),
                   cat(lambda s: s.truth["darkness"]), cat(lambda s: s.objects.height_px), name)

    @classmethod
    def stand_ins(cls, ref: DetectionRecords, name: str, rows: np.ndarray,
                  level_fraction: Sequence[float]) -> Design:
        """Reference objects ``rows`` (occlusion levels 0-2) as design rows: their distance,
        truncation and height, the occluded fraction ``level_fraction[level]``, no darkness
        and plenty of LIDAR points."""
        level = np.clip(ref.gt_occlusion[rows], 0, 2)
        return cls(ref.gt_distance_m[rows], np.asarray(level_fraction, float)[level],
                   ref.gt_occlusion[rows], ref.gt_truncation[rows],
                   np.full(len(rows), 1e4), np.zeros(len(rows)), ref.gt_height_px[rows], name)

    @classmethod
    def concatenate(cls, parts: Sequence[Design]) -> Design:
        names = ("distance_m", "occluded_fraction", "occlusion", "truncation", "lidar_points",
                 "dark", "height_px")
        return cls(*(np.concatenate([getattr(p, n) for p in parts]) for n in names),
                   parts[0].class_name)

    @classmethod
    def for_fit(cls, seqs: Sequence[WorldSequence], ref: DetectionRecords, name: str,
                min_rows: int = 10) -> Design:
        """The world's objects of class ``name``, and for every distance x occlusion cell
        (levels 0-2) where the world has fewer than ``min_rows`` of them, the reference's
        objects of that cell as stand-ins (:meth:`stand_ins`, with the median occluded fraction
        of each level among the world's objects of all classes): the world's street has no
        cyclist beyond 30 m, KITTI's train split 144, so the fit would otherwise leave the far
        end of the cyclist model unconstrained."""
        world = cls.from_world(seqs, name)
        frac = np.concatenate([np.nan_to_num(s.truth["occluded_fraction"], nan=1.0)
                               for s in seqs])
        level = np.concatenate([s.truth["occlusion"] for s in seqs])
        level_fraction = [float(np.median(frac[level == k])) if (level == k).any() else x
                          for k, x in enumerate((0.05, 0.3, 0.7))]
        ref_cells = np.where(ref.gt_occlusion <= 2, composition_cells(ref), -1)
        cells = world.cells()
        have = np.bincount(cells[cells >= 0], minlength=N_CELLS)
        thin = np.flatnonzero(have < min_rows)
        rows = np.flatnonzero(np.isin(ref_cells, thin) & (ref_cells >= 0))
        if not len(rows):
            return world
        return cls.concatenate([world, cls.stand_ins(ref, name, rows, level_fraction)])

    def cells(self) -> np.ndarray:
        """(N,) distance bin x occlusion level cell
        (:func:`workbench.analysis.detector_tables.cells_of`)."""
        return cells_of(self.distance_m, self.occlusion)


@dataclass(frozen=True)
class Target:
    """One cell of the reference: the design rows in it, the reference value and its standard
    error."""

    rows: np.ndarray
    value: float
    se: float


def _cell_targets(ref_keys: np.ndarray, sim_keys: np.ndarray, values: np.ndarray,
                  weights: np.ndarray, stat, min_ref: int, min_sim: int) -> list[Target]:
    """Targets of every key value with at least ``min_ref`` reference rows (``values`` and
    ``weights`` per reference row; ``stat(values, weights) -> (n, value, se)``) and
    ``min_sim`` design rows."""
    out = []
    for key in np.unique(ref_keys[ref_keys >= 0]):
        ref = ref_keys == key
        rows = np.flatnonzero(sim_keys == key)
        n, value, se = stat(values[ref], weights[ref])
        if n >= min_ref and len(rows) >= min_sim and np.isfinite(value):
            out.append(Target(rows, value, se))
    return out


def _weighted_quantiles(values: np.ndarray, weights: np.ndarray, qs: Sequence[float]
                        ) -> np.ndarray:
    order = np.argsort(values, kind="stable")
    v, w = values[order], weights[order]
    cum = (np.cumsum(w) - 0.5 * w) / max(w.sum(), 1e-12)
    return np.interp(qs, cum, v)


def _least_squares(loss, x0: np.ndarray, bounds: Sequence[tuple[float, float]],
                   smooth: bool) -> np.ndarray:
    """Minimise ``loss`` within ``bounds`` from ``x0``: L-BFGS-B for a smooth loss, Powell for
    one made of quantiles of fixed draws (piecewise smooth)."""
    from scipy.optimize import minimize

    if smooth:
        result = minimize(loss, x0, method="L-BFGS-B", bounds=bounds)
    else:
        result = minimize(loss, x0, method="Powell", bounds=bounds,
                          options={"xtol": 1e-3, "ftol": 1e-6, "maxfev": 4000})
    return np.asarray(result.x, np.float64)


def _with(model: ClassModel, names: Sequence[str], x: np.ndarray) -> ClassModel:
    return replace(model, **{n: float(v) for n, v in zip(names, x, strict=True)})


def _p_detect(design: Design, model: ClassModel) -> np.ndarray:
    return detector.detection_probability(
        design.distance_m, design.occluded_fraction, design.dark, design.truncation,
        design.lidar_points, design.class_name,
        DetectorConfig().with_model(design.class_name, model))


#: Search bounds of every fitted parameter (physical: noise and its growth never negative, a
#: score that never rises with distance).
BOUNDS = {
    "base": (0.0, 12.0), "far": (0.0, 1.0), "farther": (-0.5, 1.0), "occlusion": (0.0, 30.0),
    "occlusion_power": (0.3, 5.0), "truncation": (0.0, 30.0),
    "score_near": (-1.0, 20.0), "score_per_m": (0.0, 1.0), "score_flatten_per_m": (0.0, 1.0),
    "score_occlusion": (0.0, 20.0), "score_truncation": (0.0, 20.0), "score_sd": (0.1, 5.0),
    "score_sd_per_m": (-0.02, 0.1),
    "lateral_sigma_m": (0.0, 0.5), "lateral_sigma_per_m": (0.0, 0.05),
    "lateral_sigma_occlusion_m": (0.0, 1.0), "depth_factor": (0.5, 5.0), "tail_prob": (0.0, 0.5),
    "size_sigma": (0.0, 0.3), "size_sigma_per_m": (0.0, 0.01), "size_sigma_occlusion": (0.0, 0.3),
    "yaw_sigma_rad": (0.0, 0.3), "yaw_sigma_per_m": (0.0, 0.01), "yaw_sigma_occlusion": (0.0, 1.0),
    "flip_prob": (0.0, 0.2), "flip_prob_per_m": (0.0, 0.05), "flip_prob_occlusion": (0.0, 0.5),
}
FLOOR = {"recall": 0.015, "score": 0.2, "error_m": 0.01, "size": 0.003, "yaw": 0.003,
         "flip": 0.01}
DETECTION_PARAMS = ("base", "far", "farther", "occlusion", "occlusion_power", "truncation")
SCORE_PARAMS = ("score_near", "score_per_m", "score_flatten_per_m", "score_occlusion",
                "score_truncation", "score_sd", "score_sd_per_m")
POSITION_PARAMS = ("lateral_sigma_m", "lateral_sigma_per_m", "lateral_sigma_occlusion_m",
                   "depth_factor", "tail_prob")
SIZE_PARAMS = ("size_sigma", "size_sigma_per_m", "size_sigma_occlusion")
YAW_PARAMS = ("yaw_sigma_rad", "yaw_sigma_per_m", "yaw_sigma_occlusion")
FLIP_PARAMS = ("flip_prob", "flip_prob_per_m", "flip_prob_occlusion")
#: For classes with few reference objects (KITTI's train split: 1346 pedestrians, 529 cyclists
#: against 17,750 cars) the shape parameters stay fixed (occlusion_power 1, no farther or
#: flattening term, no growth of the score's spread) and only these are fitted.
SPARSE_FIXED = {"occlusion_power": 1.0, "farther": 0.0, "score_flatten_per_m": 0.0,
                "score_sd_per_m": 0.0}


def _free(names: Sequence[str], fixed: Sequence[str]) -> tuple[str, ...]:
    return tuple(n for n in names if n not in fixed)


def _fit(loss_of_model, model: ClassModel, names: Sequence[str], smooth: bool) -> ClassModel:
    if not names:
        return model
    x0 = np.clip([getattr(model, n) for n in names], [BOUNDS[n][0] for n in names],
                 [BOUNDS[n][1] for n in names])
    x = _least_squares(lambda x: loss_of_model(_with(model, names, x)), x0,
                       [BOUNDS[n] for n in names], smooth)
    return _with(model, names, x)


def fit_detection(design: Design, ref: DetectionRecords, model: ClassModel,
                  fixed: Sequence[str] = ()) -> ClassModel:
    """Stage 1: the detection-probability parameters (module docstring), less ``fixed``."""
    cells = composition_cells(ref)
    ones = np.ones(ref.num_labels)
    hit = ref.gt_detected.astype(float)
    seen_ref, seen_sim = ref.gt_occlusion <= 2, design.occlusion <= 2
    sim_cells = design.cells()
    targets = _cell_targets(np.where(ref.gt_occlusion <= 2, cells, -1),
                            np.where(seen_sim, sim_cells, -1), hit, ones, weighted_rate, 30, 10)
    trunc_ref = np.where(seen_ref, TRUNCATION.bin_index(ref.gt_truncation), -1)
    trunc_sim = np.where(seen_sim, TRUNCATION.bin_index(design.truncation), -1)
    targets += _cell_targets(trunc_ref, trunc_sim, hit, ones, weighted_rate, 30, 10)
    h_ref = np.where(seen_ref, HEIGHT.bin_index(ref.gt_height_px) * 3
                     + np.clip(ref.gt_occlusion, 0, 2), -1)
    h_sim = np.where(seen_sim, HEIGHT.bin_index(design.height_px) * 3
                     + np.clip(design.occlusion, 0, 2), -1)
    targets += _cell_targets(h_ref, h_sim, hit, ones, weighted_rate, 30, 10)

    def loss(m: ClassModel) -> float:
        p = _p_detect(design, m)
        total = 0.0
        for t in targets:
            pred = p[t.rows].mean()
            var = t.se ** 2 + pred * (1 - pred) / len(t.rows) + FLOOR["recall"] ** 2
            total += (pred - t.value) ** 2 / var
        return total

    return _fit(loss, model, _free(DETECTION_PARAMS, fixed), smooth=True)


#: Stratified uniforms for the score and noise stages (common random numbers).
_K = 8


def _stratified(n: int, k: int = _K, seed: int = 0) -> np.ndarray:
    """(n, k) uniforms, one per stratum ((j + U) / k) per row, rows shuffled per column."""
    rng = np.random.default_rng(seed)
    u = (np.arange(k)[None, :] + rng.random((n, k))) / k
    return np.take_along_axis(u, rng.permuted(np.tile(np.arange(k), (n, 1)), axis=1), axis=1)


def _quantile_targets(design: Design, ref: DetectionRecords, values: np.ndarray,
                      qs: Sequence[float], min_ref: int = 30) -> list[tuple[Target, float]]:
    """(target, q) per distance x occlusion cell (levels 0-2) and quantile, of the reference's
    ``values`` (per label, NaN where not detected)."""
    cells = np.where(ref.gt_occlusion <= 2, composition_cells(ref), -1)
    sim_cells = np.where(design.occlusion <= 2, design.cells(), -1)
    out = []
    for q in qs:
        def stat(v, w, q=q):
            return weighted_quantile(v, w, q)
        for t in _cell_targets(cells, sim_cells, values, np.isfinite(values).astype(float),
                               stat, min_ref, 10):
            out.append((t, q))
    return out


def fit_scores(design: Design, ref: DetectionRecords, model: ClassModel,
               fixed: Sequence[str] = ()) -> ClassModel:
    """Stage 2: the score parameters (module docstring), less ``fixed``."""
    targets = _quantile_targets(design, ref, ref.gt_score, (0.1, 0.5, 0.9))
    u = _stratified(len(design.distance_m), seed=1)
    p = _p_detect(design, model)
    cfg = DetectorConfig()

    def loss(m: ClassModel) -> float:
        mean, sd = detector.score_mean_sd(design.distance_m, design.occluded_fraction,
                                          design.dark, design.truncation, design.class_name,
                                          cfg.with_model(design.class_name, m))
        s = detector.truncated_normal(mean[:, None], sd[:, None], u)
        total = 0.0
        for t, q in targets:
            pred = _weighted_quantiles(s[t.rows].ravel(), np.repeat(p[t.rows], _K), [q])[0]
            total += (pred - t.value) ** 2 / (t.se ** 2 + FLOOR["score"] ** 2)
        return total

    return _fit(loss, model, _free(SCORE_PARAMS, fixed), smooth=False)


def _noise_fit(design: Design, ref: DetectionRecords, model: ClassModel,
               names: Sequence[str], specs, predict) -> ClassModel:
    """Fit ``names`` so that ``predict(model) -> {key: (N, K) samples}`` matches the
    reference's ``specs`` = [(key, reference values per label, quantiles, floor)]."""
    p = _p_detect(design, model)
    targets = [(key, t, q, floor) for key, values, qs, floor in specs
               for t, q in _quantile_targets(design, ref, values, qs)]

    def loss(m: ClassModel) -> float:
        samples = predict(m)
        total = 0.0
        for key, t, q, floor in targets:
            s = samples[key][t.rows]
            pred = _weighted_quantiles(s.ravel(), np.repeat(p[t.rows], s.shape[1]), [q])[0]
            total += (pred - t.value) ** 2 / (t.se ** 2 + floor ** 2)
        return total

    return _fit(loss, model, names, smooth=False)


def fit_noise(design: Design, ref: DetectionRecords, model: ClassModel) -> ClassModel:
    """Stage 3: position, size, yaw and flip parameters (module docstring)."""
    n = len(design.distance_m)
    rng = np.random.default_rng(2)
    z = rng.standard_normal((6, n, _K))
    u_tail = _stratified(n, seed=3)

    def noise(m: ClassModel) -> detector.BoxNoise:
        return detector.box_noise(design.distance_m, design.occluded_fraction, design.dark,
                                  design.class_name,
                                  DetectorConfig().with_model(design.class_name, m))

    def position(m: ClassModel) -> dict[str, np.ndarray]:
        b = noise(m)
        sigma = np.where(u_tail < b.tail_prob[:, None], detector.TAIL_SCALE, 1.0) \
            * b.lateral_m[:, None]
        return {"centre": sigma * np.hypot(b.depth_factor[:, None] * z[0], z[1])}

    model = _noise_fit(design, ref, model, POSITION_PARAMS,
                       [("centre", ref.gt_centre_error_m, (0.5, 0.9), FLOOR["error_m"])],
                       position)

    def size(m: ClassModel) -> dict[str, np.ndarray]:
        return {"size": noise(m).size[:, None] * np.abs(z[2:5]).mean(axis=0)}

    model = _noise_fit(design, ref, model, SIZE_PARAMS,
                       [("size", ref.gt_size_error, (0.5,), FLOOR["size"])], size)

    def yaw(m: ClassModel) -> dict[str, np.ndarray]:
        return {"yaw": np.minimum(noise(m).yaw_rad[:, None] * np.abs(z[5]), np.pi / 2)}

    model = _noise_fit(design, ref, model, YAW_PARAMS,
                       [("yaw", ref.gt_yaw_error_rad, (0.5,), FLOOR["yaw"])], yaw)
    return fit_flips(design, ref, model)


def fit_flips(design: Design, ref: DetectionRecords, model: ClassModel) -> ClassModel:
    """The flip probability (smooth: the expected flip rate of each cell)."""
    p = _p_detect(design, model)
    cells = np.where(ref.gt_occlusion <= 2, composition_cells(ref), -1)
    sim_cells = np.where(design.occlusion <= 2, design.cells(), -1)
    targets = _cell_targets(np.where(ref.gt_detected, cells, -1), sim_cells,
                            ref.gt_yaw_flipped.astype(float), np.ones(ref.num_labels),
                            weighted_rate, 30, 10)

    def loss(m: ClassModel) -> float:
        rate = detector.box_noise(design.distance_m, design.occluded_fraction, design.dark,
                                  design.class_name,
                                  DetectorConfig().with_model(design.class_name, m)).flip_prob
        total = 0.0
        for t in targets:
            pred = float((rate[t.rows] * p[t.rows]).sum() / max(p[t.rows].sum(), 1e-12))
            total += (pred - t.value) ** 2 / (t.se ** 2 + FLOOR["flip"] ** 2)
        return total

    return _fit(loss, model, FLIP_PARAMS, smooth=True)


def fit_false_positives(ref: DetectionRecords, model: ClassModel) -> ClassModel:
    """Stage 4: false positives per frame, their Weibull score and range; duplicates."""
    background = ref.kind_mask("background")
    rate = background.sum() / max(ref.n_frames, 1)
    # Weibull above SCORE_MIN: log(s - min) = log(scale) + log(-log(1 - q)) / shape.
    qs = np.linspace(0.1, 0.9, 9)
    excess = np.quantile(ref.det_score[background], qs) - detector.SCORE_MIN
    slope, intercept = np.polyfit(np.log(-np.log1p(-qs)), np.log(np.maximum(excess, 1e-3)), 1)
    # Range: the band [a, b] ahead whose distances (forward / cos(bearing), bearing uniform in
    # +-0.6 rad) have the reference's 10th and 90th percentiles.
    rng = np.random.default_rng(4)
    u, bearing = rng.random(20000), rng.uniform(-0.6, 0.6, 20000)
    want = np.quantile(ref.det_distance_m[background], [0.1, 0.5, 0.9])

    def loss(x: np.ndarray) -> float:
        a, b = min(x), max(x)
        dist = (a + (b - a) * u) / np.cos(bearing)
        return float(((np.quantile(dist, [0.1, 0.5, 0.9]) - want) ** 2).sum())

    a, b = sorted(_least_squares(loss, np.array(model.fp_range_m), [(2.0, 100.0)] * 2,
                                 smooth=False))
    duplicates = ref.kind_mask("duplicate").sum() / max(ref.kind_mask("tp").sum(), 1)
    return replace(model, false_positives_per_frame=float(rate), fp_score_scale=float(
        np.exp(intercept)), fp_score_shape=float(1.0 / slope), fp_range_m=(float(a), float(b)),
        duplicate_prob=float(duplicates))


def rescale_false_positives(seqs: Sequence[WorldSequence], ref: DetectionRecords,
                            cls: str, model: ClassModel) -> ClassModel:
    """Stage 5: scale the false-positive rate so that the redrawn world has the reference's
    background detections per frame (some drawn false boxes fall on labelled objects and are
    dropped, or outside the image)."""
    config = DetectorConfig().with_model(cls, model)
    rec = measure_world(seqs, cls, config)
    have = rec.kind_mask("background").sum() / max(rec.n_frames, 1)
    want = ref.kind_mask("background").sum() / max(ref.n_frames, 1)
    if have <= 0:
        return model
    return replace(model, false_positives_per_frame=float(
        model.false_positives_per_frame * want / have))


def fit_class(seqs: Sequence[WorldSequence], ref: DetectionRecords, cls: str,
              model: ClassModel, sparse: bool | None = None) -> ClassModel:
    """All stages for one class, starting from ``model``; ``sparse`` (default: fewer than 5000
    reference objects) fixes the shape parameters of :data:`SPARSE_FIXED`."""
    design = Design.for_fit(seqs, ref, tracked_class(cls).name)
    fixed: tuple[str, ...] = ()
    if sparse if sparse is not None else ref.num_labels < 5000:
        model = replace(model, **SPARSE_FIXED)
        fixed = tuple(SPARSE_FIXED)
    model = fit_detection(design, ref, model, fixed)
    model = fit_scores(design, ref, model, fixed)
    model = fit_noise(design, ref, model)
    model = fit_false_positives(ref, model)
    return rescale_false_positives(seqs, ref, cls, model)


def fit_detector(world: str | Path, kitti: str | Path,
                 classes: Sequence[str] = ("Car", "Pedestrian", "Cyclist"),
                 start: DetectorConfig = detector.POINTRCNN_LIKE) -> DetectorConfig:
    """The detector config fitted to PointRCNN on ``kitti``'s train split, on the daytime
    sequences of the generated ``world`` (module docstring)."""
    seqs = load_world(world)
    config = start
    for cls in classes:
        ref = measure_kitti(kitti, cls)
        config = config.with_model(cls, fit_class(seqs, ref, cls, config.model(cls)))
    return config


def model_source(name: str, model: ClassModel, digits: int = 4) -> str:
    """``model`` as the Python source of a ClassModel (for :mod:`workbench.sim.detector`)."""
    def fmt(v):
        if isinstance(v, tuple):
            return "(" + ", ".join(fmt(x) for x in v) + ")"
        return repr(float(f"{v:.{digits}g}"))

    import textwrap

    body = ", ".join(f"{k}={fmt(v)}" for k, v in model.as_dict().items())
    return f"{name} = ClassModel(\n" + textwrap.fill(
        body, 99, initial_indent="    ", subsequent_indent="    ") + ")"
