"""Training in Rerun: the training observer behind ``python -m tracker.train --rrd PATH``.

The core's training loop (:func:`tracker.learn.train.train`) returns its per-step records as
data; this observer turns them into a recording (the core never imports rerun; the training
command finds this class through the ``mot_workbench.training_observers`` entry point ``rrd``).

Entities, on the ``step`` timeline (public paths, listed in the README):

- ``train/loss/hinge`` (the step's loss per detection: the structured hinge in end2end, the
  summed BCE in piecewise and in end2end's pre-training epochs) and ``train/loss/task``
  (Delta(y*, y_hat) per detection, hinge steps only);
- ``train/theta/new`` and ``train/theta/end``: the learned scalars;
- ``train/val/matching_error`` (validation steps) and ``train/val/mota`` (epoch ends);
- ``train/val_window``: the fixed validation window in bird's-eye view, metres (x right,
  forward up): ``footprints`` (true detections white, false ones grey, kept by y* filled
  green), ``wrongly_chosen`` (red: links in y* but not in y_hat) and ``wrongly_rejected``
  (yellow: links in y_hat but not in y*), redrawn at every validation step.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

APPLICATION_ID = "mot_workbench_training"


def blueprint() -> rrb.Blueprint:
    return rrb.Blueprint(rrb.Horizontal(
        rrb.Vertical(rrb.TimeSeriesView(name="loss", origin="/train/loss"),
                     rrb.TimeSeriesView(name="new / end", origin="/train/theta"),
                     rrb.TimeSeriesView(name="validation", origin="/train/val")),
        rrb.Spatial2DView(name="validation window (BEV)", origin="/train/val_window"),
        column_shares=[2, 3]), rrb.TimePanel(timeline="step", state="collapsed"))


class RrdTrainingObserver:
    """Writes a training run's records to an .rrd file (module docstring)."""

    def __init__(self, path: str | Path):
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.rec = rr.RecordingStream(APPLICATION_ID, recording_id=f"train-{path.stem}")
        self.rec.save(str(path), default_blueprint=blueprint())
        self.rec.send_recording_name(f"training {path.stem}")
        for entity, colour in (("train/loss/hinge", (230, 80, 60)),
                               ("train/loss/task", (70, 130, 240)),
                               ("train/theta/new", (60, 200, 90)),
                               ("train/theta/end", (240, 150, 50)),
                               ("train/val/matching_error", (200, 120, 200)),
                               ("train/val/mota", (60, 200, 160))):
            self.rec.log(entity, rr.SeriesLines(colors=[colour], names=entity.rsplit("/", 1)[1]),
                         static=True)

    def on_step(self, record) -> None:
        """Log one :class:`tracker.learn.train.StepRecord`."""
        rec = self.rec
        rec.set_time("step", sequence=int(record.step))
        rec.log("train/loss/hinge", rr.Scalars(float(record.loss)))
        if record.task_loss is not None:
            rec.log("train/loss/task", rr.Scalars(float(record.task_loss)))
        rec.log("train/theta/new", rr.Scalars(float(record.theta_new)))
        rec.log("train/theta/end", rr.Scalars(float(record.theta_end)))
        if record.val_matching_error is not None and np.isfinite(record.val_matching_error):
            rec.log("train/val/matching_error", rr.Scalars(float(record.val_matching_error)))
        if record.val_window is not None:
            self._log_window(record.val_window)

    def on_epoch(self, record) -> None:
        """Log one :class:`tracker.learn.train.EpochRecord` (at the current step)."""
        if record.val is not None and np.isfinite(record.val["mota"]):
            self.rec.log("train/val/mota", rr.Scalars(float(record.val["mota"])))

    def _log_window(self, view) -> None:
        rec = self.rec
        # BEV in metres, forward (z) drawn up: screen y = -z.
        corners = np.asarray(view.corners_xz_m, np.float64) * [1.0, -1.0]
        strips = [np.vstack([c, c[:1]]) for c in corners]
        colours = np.where(view.true_det[:, None], [[235, 235, 235]], [[120, 120, 120]])
        colours = np.where(view.chosen_det[:, None], [[60, 220, 90]], colours).astype(np.uint8)
        rec.log("train/val_window/footprints", rr.LineStrips2D(
            strips, colors=colours, radii=0.05,
            labels=[f"{'true' if t else 'false'}{' kept' if c else ''}"
                    for t, c in zip(view.true_det, view.chosen_det, strict=True)]),
            rr.AnyValues(true_detection=np.asarray(view.true_det, bool),
                         kept_by_y_star=np.asarray(view.chosen_det, bool)))
        centre = corners.mean(axis=1)
        for name, mask, colour in (("wrongly_chosen", view.wrongly_chosen, (255, 30, 30)),
                                   ("wrongly_rejected", ~view.wrongly_chosen, (255, 220, 0))):
            src, dst = view.link_src[mask], view.link_dst[mask]
            if len(src) == 0:
                rec.log(f"train/val_window/{name}", rr.LineStrips2D.cleared())
                continue
            rec.log(f"train/val_window/{name}", rr.LineStrips2D(
                np.stack([centre[src], centre[dst]], axis=1), colors=[colour], radii=0.12))
        rec.log("train/val_window/title", rr.TextDocument(
            f"sequence {view.sequence}, frames {view.frames[0]}-{view.frames[1] - 1}: "
            f"{int(view.wrongly_chosen.sum())} links wrongly chosen, "
            f"{int((~view.wrongly_chosen).sum())} wrongly rejected"))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
