"""Tracking a labelled sequence with a net and scoring it (devkit MOTA; tracker.metrics)."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from tracker.boxes import BoxesCam
from tracker.costs.learned import LearnedCostModel
from tracker.learn.data import LabelledSequence
from tracker.metrics import EvalConfig, evaluate
from tracker.metrics.clear import MotCounts
from tracker.nets import TrackingNet
from tracker.track import Tracker, TrackerConfig


def track_sequences(net: TrackingNet, sequences: Iterable[LabelledSequence],
                    config: TrackerConfig) -> dict[str, BoxesCam]:
    """Tracks per sequence, exactly as ``python -m tracker.track`` would produce them (with
    the backend tracking uses: numpy for a net without appearance branches)."""
    model = LearnedCostModel.from_net(net)
    tracker = Tracker(model, config, reduced_costs=False, keep_records=False)
    out = {}
    for seq in sequences:
        # The sequence's inputs are those the tracker would compute (same detections).
        model.remember_inputs(seq.detections, seq.sensors, seq.inputs)
        result = tracker.track_detections(seq.detections, seq.num_frames,
                                          seq.sensors.T_world_from_cam, sensors=seq.sensors)
        out[seq.name] = result.tracks
    return out


def sequence_counts(sequences: list[LabelledSequence], tracks: dict[str, BoxesCam],
                    cls: str = "car") -> dict[str, MotCounts]:
    """Per-sequence devkit counts (2D)."""
    ev = evaluate({s.name: s.gt for s in sequences}, tracks,
                  {s.name: s.num_frames for s in sequences}, EvalConfig(cls=cls.lower(),
                                                                        mode="2d"))
    return dict(ev.counts)


def summarise(counts: Iterable[MotCounts]) -> dict[str, Any]:
    """MOTA, MOTP, MT, ML, IDS, FRAG, FP, FN of summed counts (tracker.metrics.clear_mot)."""
    from tracker.metrics.clear import clear_mot

    total = clear_mot(MotCounts.combine(list(counts)))
    return {"mota": total.mota, "motp": total.motp, "mt": total.mt, "ml": total.ml,
            "ids": total.ids, "frag": total.frag, "fp": total.fp, "fn": total.fn}
