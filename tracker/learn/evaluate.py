"""Tracking labelled sequences with a cost model and counting its errors (devkit; tracker.metrics).

Both fits score with these (:mod:`tracker.fit`, :mod:`tracker.learn`): tracks exactly as
``python -m tracker.track`` writes them, counts per sequence, and one summary of summed counts.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from tracker.boxes import BoxesCam
from tracker.config import TrackerConfig
from tracker.costs import CostModel
from tracker.costs.learned import LearnedCostModel
from tracker.learn.data import LabelledSequence
from tracker.metrics import EvalConfig, Evaluation, evaluate
from tracker.metrics.clear import MotCounts, clear_mot
from tracker.metrics.hota import HotaCounts, evaluate_hota
from tracker.tracking import Tracker


def track_sequences(model: CostModel, sequences: Iterable[LabelledSequence],
                    config: TrackerConfig) -> dict[str, BoxesCam]:
    """Tracks per sequence name, exactly as ``python -m tracker.track`` would produce them with
    ``model`` and ``config`` (the sequence's ego-motion poses and sensors; a net's model is
    ``LearnedCostModel.from_net(net)``, the numpy backend for a net without appearance)."""
    tracker = Tracker(model, config, reduced_costs=False, keep_records=False)
    out = {}
    for seq in sequences:
        if isinstance(model, LearnedCostModel):
            # The sequence's inputs are those the tracker would compute (same detections).
            model.remember_inputs(seq.detections, seq.sensors, seq.inputs)
        result = tracker.track_detections(seq.detections, seq.num_frames,
                                          seq.sensors.T_world_from_cam, sensors=seq.sensors)
        out[seq.name] = result.tracks
    return out


def sequence_counts(sequences: Iterable[LabelledSequence], tracks: dict[str, BoxesCam],
                    cls: str = "car") -> dict[str, MotCounts]:
    """Devkit counts (2D) per sequence name of ``tracks`` (by name) against the labels."""
    return dict(evaluation(sequences, tracks, cls).counts)


def sequence_metrics(sequences: Iterable[LabelledSequence], tracks: dict[str, BoxesCam],
                     cls: str = "car") -> tuple[dict[str, MotCounts], dict[str, HotaCounts]]:
    """:func:`sequence_counts` and the HOTA counts (2D, :mod:`tracker.metrics.hota`, on the
    boxes the devkit's rules score) per sequence name, of one evaluation."""
    sequences = list(sequences)
    ev = evaluation(sequences, tracks, cls)
    hota = evaluate_hota(ev, {s.name: s.gt for s in sequences}, tracks)
    return dict(ev.counts), dict(hota.counts)


def evaluation(sequences: Iterable[LabelledSequence], tracks: dict[str, BoxesCam],
               cls: str = "car") -> Evaluation:
    """The devkit evaluation (2D) of ``tracks`` against the sequences' labels."""
    sequences = list(sequences)
    return evaluate({s.name: s.gt for s in sequences}, tracks,
                    {s.name: s.num_frames for s in sequences},
                    EvalConfig(cls=cls.lower(), mode="2d"))


def summarise(counts: Iterable[MotCounts]) -> dict[str, Any]:
    """MOTA, MOTP, MT, ML (fractions), IDS, FRAG, FP, FN (ints) of summed counts
    (:func:`tracker.metrics.clear.clear_mot`; MOTA is -inf without GT)."""
    total = clear_mot(MotCounts.combine(counts))
    return {"mota": total.mota, "motp": total.motp, "mt": total.mt, "ml": total.ml,
            "ids": total.ids, "frag": total.frag, "fp": total.fp, "fn": total.fn}
