"""Per-condition tables: the paper's error histograms, and FP / FN / ID switches by condition.

Conditions (:data:`CONDITIONS`), each with fixed bins plus a last ``n/a`` bin for rows where it
is undefined, so that every table's counts add up to its totals:

- ``occlusion``: the GT's occlusion level 0-3 (n/a for false detections and FP);
- ``truncation``: the GT's truncation (KITTI tracking levels 0 / 1 / 2; a fraction in (0, 1]
  falls in level 1's bin);
- ``distance_m``: ground-plane range of the box from the camera, metres;
- ``height_px``: image-box height, pixels (the devkit ignores unmatched results <= 25 px);
- ``iou_gt``: a detection's best 2D IoU with a GT box of the class (the paper's "precision");
  for an error event the best IoU with the other side (:class:`~tracker.metrics.ErrorRecords`);
- ``brightness`` and ``contrast``: mean and standard deviation of the grey level (0-255) inside
  the image box, n/a without images (real KITTI detections-only data).

Rows: a detection's conditions are its own box's (distance, height, IoU, lighting) and its
matched GT's (occlusion, truncation). A candidate link takes the conditions of its later end
(the detection whose incoming decision the link is). An error event takes its GT box's
conditions, a false positive its result box's. The *link error rate* of a bin is the share of
its candidate links whose LP decision differs from the ground truth (the ground-truth
assignment of :func:`workbench.analysis.blame.ground_truth_assignment`, or
:func:`workbench.analysis.links.link_truth` without the rebuilt windows): chosen false links
plus rejected true ones, the "wrongly classified links" of Frossard & Urtasun's error
histograms.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

NA = "n/a"
DISTANCE_BINS_M = (0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 80.0, 1000.0)


@dataclass(frozen=True)
class Condition:
    """One condition: name, axis label and bin edges (values in ``[edges[k], edges[k+1])`` fall
    in bin k; values outside every bin, NaN or the -1 sentinel fall in the last, ``n/a`` bin)."""

    name: str
    label: str
    edges: tuple[float, ...]
    bin_labels: tuple[str, ...]

    @property
    def n_bins(self) -> int:
        """Bins including the trailing ``n/a`` bin."""
        return len(self.bin_labels) + 1

    @property
    def labels(self) -> tuple[str, ...]:
        return (*self.bin_labels, NA)

    def bin_index(self, values: np.ndarray) -> np.ndarray:
        """(K,) int64 bin of each value; ``len(bin_labels)`` (= n/a) where undefined."""
        values = np.asarray(values, np.float64)
        edges = np.asarray(self.edges)
        index = np.searchsorted(edges, values, side="right") - 1
        inside = np.isfinite(values) & (values >= edges[0]) & (values < edges[-1])
        return np.where(inside, index, len(self.bin_labels)).astype(np.int64)


def _range_labels(edges, unit: str = "") -> tuple[str, ...]:
    labels = [f"{a:g}-{b:g}{unit}" for a, b in zip(edges[:-2], edges[1:-1], strict=True)]
    return (*labels, f">={edges[-2]:g}{unit}")


_DISTANCE = DISTANCE_BINS_M
_HEIGHT = (0.0, 25.0, 40.0, 60.0, 100.0, 150.0, 1e9)
_IOU = (0.0, 0.3, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0 + 1e-9)
_BRIGHTNESS = (0.0, 30.0, 60.0, 90.0, 120.0, 160.0, 256.0)
_CONTRAST = (0.0, 10.0, 20.0, 30.0, 45.0, 60.0, 1e9)

#: The conditions of the report and the replay, in display order.
CONDITIONS = (
    Condition("occlusion", "occlusion level", (0, 1, 2, 3, 4), ("0", "1", "2", "3")),
    Condition("truncation", "truncation level", (0.0, 1e-9, 1.0 + 1e-9, 2.0 + 1e-9),
              ("0", "1 (or a fraction)", "2")),
    Condition("distance_m", "distance (m)", _DISTANCE, _range_labels(_DISTANCE, " m")),
    Condition("height_px", "2D box height (px)", _HEIGHT,
              ("<25 px", "25-40 px", "40-60 px", "60-100 px", "100-150 px", ">=150 px")),
    Condition("iou_gt", "IoU with GT (precision)", _IOU,
              ("<0.3", "0.3-0.5", "0.5-0.6", "0.6-0.7", "0.7-0.8", "0.8-0.9", ">=0.9")),
    Condition("brightness", "brightness (grey mean)", _BRIGHTNESS,
              _range_labels(_BRIGHTNESS[:-1] + (1e9,))),
    Condition("contrast", "contrast (grey std)", _CONTRAST, _range_labels(_CONTRAST)),
)
CONDITION_NAMES = tuple(c.name for c in CONDITIONS)
BY_NAME = {c.name: c for c in CONDITIONS}


@dataclass(frozen=True, eq=False)
class ConditionValues:
    """Condition values of K rows (detections or error events): name -> (K,) float64, NaN or
    -1 where undefined (see :data:`CONDITIONS`)."""

    values: dict[str, np.ndarray]

    def __len__(self) -> int:
        return len(next(iter(self.values.values()))) if self.values else 0

    def bins(self) -> dict[str, np.ndarray]:
        """name -> (K,) bin index of every row."""
        return {c.name: c.bin_index(self.values[c.name]) for c in CONDITIONS}

    def __getitem__(self, index) -> ConditionValues:
        return ConditionValues({k: v[index] for k, v in self.values.items()})

    @classmethod
    def concatenate(cls, parts: list[ConditionValues]) -> ConditionValues:
        if not parts:
            return cls({name: np.zeros(0) for name in CONDITION_NAMES})
        return cls({name: np.concatenate([p.values[name] for p in parts])
                    for name in CONDITION_NAMES})


@dataclass(frozen=True, eq=False)
class ConditionHistogram:
    """One condition's table, B = ``condition.n_bins`` bins (the last is ``n/a``).

    detections: (B,) int64, detections per bin; links: (B,) candidate links per bin (by their
    later end); link_errors: (B,) of them wrongly decided; errors: kind -> (B,) error events
    per bin (FP, FN, IDS, FRAG); codes: the same by the finer error code (FP, MISS, DROP, FN,
    IDS, FRAG: :data:`workbench.analysis.events.ERROR_CODES`), empty when not given.
    """

    condition: Condition
    detections: np.ndarray
    links: np.ndarray
    link_errors: np.ndarray
    errors: dict[str, np.ndarray]
    codes: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def detection_share(self) -> np.ndarray:
        """(B,) fraction of the detections in each bin."""
        total = self.detections.sum()
        return self.detections / total if total else np.zeros(len(self.detections))

    @property
    def link_error_rate(self) -> np.ndarray:
        """(B,) wrongly decided links / candidate links of the bin (NaN for an empty bin)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(self.links > 0, self.link_errors / np.maximum(self.links, 1), np.nan)

    def as_dict(self) -> dict:
        return {"condition": self.condition.name, "bins": list(self.condition.labels),
                "detections": self.detections.tolist(), "links": self.links.tolist(),
                "link_errors": self.link_errors.tolist(),
                "link_error_rate": [None if np.isnan(x) else float(x)
                                    for x in self.link_error_rate],
                "errors": {k: v.tolist() for k, v in self.errors.items()},
                **({"error_codes": {k: v.tolist() for k, v in self.codes.items()}}
                   if self.codes else {})}


def condition_histograms(detections: ConditionValues, link_dst: np.ndarray,
                         link_wrong: np.ndarray, events: ConditionValues,
                         event_kind: np.ndarray, event_code: np.ndarray | None = None
                         ) -> list[ConditionHistogram]:
    """The table of every condition.

    Args:
        detections: conditions of the run's N detections.
        link_dst: (L,) detection row of each candidate link's later end.
        link_wrong: (L,) bool, the link's decision differs from the ground truth.
        events: conditions of K error events; event_kind: (K,) their devkit kind (FP, FN,
            IDS, FRAG); event_code: (K,) their finer error code, or None.
    """
    from workbench.analysis.events import ERROR_CODES, ERROR_KINDS

    det_bins, event_bins = detections.bins(), events.bins()
    out = []
    for c in CONDITIONS:
        b = det_bins[c.name]
        link_bins = b[link_dst]
        out.append(ConditionHistogram(
            condition=c,
            detections=np.bincount(b, minlength=c.n_bins),
            links=np.bincount(link_bins, minlength=c.n_bins),
            link_errors=np.bincount(link_bins[link_wrong], minlength=c.n_bins),
            errors={k: np.bincount(event_bins[c.name][event_kind == k], minlength=c.n_bins)
                    for k in ERROR_KINDS},
            codes={} if event_code is None else {
                k: np.bincount(event_bins[c.name][event_code == k], minlength=c.n_bins)
                for k in ERROR_CODES},
        ))
    return out


# ------------------------------------------------------------------ condition values of a run
def detection_conditions(detections, gt, detection_gt_id: np.ndarray, cls: str,
                         lighting: tuple[np.ndarray, np.ndarray] | None = None
                         ) -> ConditionValues:
    """Conditions of N frame-sorted detections.

    Args:
        detections: BoxesCam (N rows); gt: all label rows of the sequence.
        detection_gt_id: (N,) GT track id each detection shows, or -1
            (:func:`tracker.association.match_to_ground_truth`).
        cls: the tracked class (its labels and its neutral class's count for ``iou_gt``).
        lighting: (N,) brightness and (N,) contrast, or None (no images: n/a).
    """
    from tracker.classes import tracked_class
    from tracker.geometry import pairwise_iou_2d
    from tracker.metrics.matching import frame_pairs

    n = len(detections)
    objects = gt[np.isin(gt.cls, (tracked_class(cls).name, *tracked_class(cls).neutral))]
    objects = objects[np.argsort(objects.frame, kind="stable")]
    occlusion, truncation = np.full(n, -1.0), np.full(n, -1.0)
    if len(objects) and n:
        # (frame, id) -> GT row, by a sorted key search.
        span = int(max(objects.track_id.max(), detection_gt_id.max(initial=0))) + 1
        keys = objects.frame * span + objects.track_id
        order = np.argsort(keys)
        wanted = detections.frame * span + detection_gt_id
        pos = np.clip(np.searchsorted(keys[order], wanted), 0, len(keys) - 1)
        found = (detection_gt_id >= 0) & (keys[order][pos] == wanted)
        rows = order[pos[found]]
        occlusion[found] = objects.occlusion[rows]
        truncation[found] = objects.truncation[rows]
    best_iou = np.zeros(n)
    if len(objects) and n:
        n_frames = int(max(objects.frame.max(), detections.frame.max())) + 1
        pair_d, pair_g = frame_pairs(detections.frame, objects.frame, n_frames)
        np.maximum.at(best_iou, pair_d, pairwise_iou_2d(detections.box2d_px[pair_d],
                                                        objects.box2d_px[pair_g]))
    brightness, contrast = lighting if lighting is not None else (np.full(n, np.nan),) * 2
    return ConditionValues({
        "occlusion": occlusion, "truncation": truncation, "distance_m": detections.distance_m,
        "height_px": detections.height_px, "iou_gt": best_iou,
        "brightness": np.asarray(brightness, np.float64),
        "contrast": np.asarray(contrast, np.float64)})


def event_conditions(records, lighting: tuple[np.ndarray, np.ndarray] | None = None
                     ) -> ConditionValues:
    """Conditions of K error events (:class:`~tracker.metrics.ErrorRecords` rows): GT fields
    from the GT box, the rest from the records; ``lighting`` (K,) brightness and contrast of
    each event's box (GT box, else result box), or None."""
    k = len(records)
    brightness, contrast = lighting if lighting is not None else (np.full(k, np.nan),) * 2
    return ConditionValues({
        "occlusion": records.occlusion.astype(np.float64), "truncation": records.truncation,
        "distance_m": records.distance_m, "height_px": records.height_px,
        "iou_gt": records.iou, "brightness": np.asarray(brightness, np.float64),
        "contrast": np.asarray(contrast, np.float64)})


def box_lighting(sequence, boxes) -> tuple[np.ndarray, np.ndarray] | None:
    """(K,) brightness and contrast of K boxes (BoxesCam of one sequence, any frames) from the
    sequence's images, or None when it has none. Reads each frame's image once."""
    if not sequence.sensors["image_02"]:
        return None
    import cv2

    from workbench.analysis.conditions import box_grey_statistics

    k = len(boxes)
    brightness, contrast = np.full(k, np.nan), np.full(k, np.nan)
    order = np.argsort(boxes.frame, kind="stable")
    frames = boxes.frame[order]
    bounds = np.flatnonzero(np.r_[True, frames[1:] != frames[:-1], True]) if k else [0]
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        image = sequence.frame(int(frames[a])).image()
        if image is None:
            continue
        grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        rows = order[a:b]
        brightness[rows], contrast[rows] = box_grey_statistics(grey, boxes.box2d_px[rows])
    return brightness, contrast
