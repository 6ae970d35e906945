"""What training returns as data: per-step and per-epoch records, the validation window's view,
and the trained model (:func:`tracker.learn.train.train`; the workbench's training observer
draws the records, :mod:`tracker.learn.cv` sums them per fold)."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from tracker.config import TrackerConfig
from tracker.nets import TrackingNet


@dataclass(frozen=True, eq=False)
class ValidationView:
    """Where the model still errs on one fixed validation window, for drawing in BEV.

    corners_xz_m: (N, 4, 2) footprints (x, z) in the window's reference camera frame;
    true_det: (N,) bool; chosen_det: (N,) bool y*_det (loss-augmented); link_src / link_dst:
    (K,) detection rows of the links where y* differs from y_hat, with ``wrongly_chosen``
    (K,) bool (True: y* = 1, y_hat = 0; False: wrongly rejected).
    """

    sequence: str
    frames: tuple[int, int]
    corners_xz_m: np.ndarray
    true_det: np.ndarray
    chosen_det: np.ndarray
    link_src: np.ndarray
    link_dst: np.ndarray
    wrongly_chosen: np.ndarray


@dataclass(frozen=True, eq=False)
class StepRecord:
    """One optimiser step. ``loss`` is the hinge (end2end) or the summed BCE (piecewise, and
    end2end's pre-training epochs) per detection; ``task_loss`` Delta(y*, y_hat) per detection
    (hinge steps, else None);
    ``val_matching_error`` / ``val_window`` only on validation steps (else None)."""

    step: int
    epoch: int
    loss: float
    task_loss: float | None
    theta_new: float
    theta_end: float
    val_matching_error: float | None = None
    val_window: ValidationView | None = None

    def to_json(self) -> dict[str, Any]:
        return {k: v for k, v in asdict(self).items() if k != "val_window"}


@dataclass(frozen=True, eq=False)
class EpochRecord:
    """End of an epoch: mean loss, and the validation sequences' devkit figures if any."""

    epoch: int
    mean_loss: float
    val: dict[str, Any] | None
    seconds: float


@dataclass(frozen=True, eq=False)
class TrainedModel:
    """What tracks: the net and the tracker settings (output post-processing fitted)."""

    net: TrackingNet
    tracker: TrackerConfig


@dataclass(eq=False)
class TrainResult:
    net: TrackingNet
    tracker: TrackerConfig
    steps: list[StepRecord]
    epochs: list[EpochRecord]
    best_epoch: int | None
