"""Leave-sequences-out cross-validation of a training configuration on labelled sequences.

The sequences are split into folds (:func:`tracker.learn.data.default_folds`). For every fold a
model is trained on the other folds' sequences only and, after every epoch, it tracks the fold's
held-out sequences (the devkit MOTA of exactly what ``python -m tracker.track`` would write)
and scores their candidate pairs (:mod:`tracker.learn.matching`; the match net on the velocities
of that epoch's first pass, as the table scores it). Nothing about a held-out
sequence is seen by its fold's training.

The number of epochs is itself chosen without looking at the sequence it is scored on: for
every fold, the epoch with the best summed MOTA over the *other* folds' held-out sequences is
taken, and that fold's counts at that epoch are what the cross-validated figures sum
(:attr:`CVResult.nested`). The plain per-epoch table (all folds at the same epoch) is reported
too; the shipped model is trained on every sequence for the epoch count that table picks.

Next to the figures of all folds together, each fold's own at its nested epoch
(:meth:`CVResult.fold_rows`: MOTA, HOTA, the match net's error on its sequences) and their
spread across folds (:func:`fold_spread`: mean, standard deviation, lowest, highest): how
far one unseen group of sequences can fall from the pooled figure.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tracker.config import TrackerConfig
from tracker.costs.learned import LearnedCostModel
from tracker.learn.data import LabelledSequence, first_pass_velocity
from tracker.learn.evaluate import sequence_metrics, summarise, track_sequences
from tracker.learn.matching import (
    CandidatePairs,
    MatchingResult,
    candidate_pairs,
    classic_scores,
    leave_one_out_errors,
    net_pair_scores,
)
from tracker.learn.records import EpochRecord, StepRecord, TrainedModel
from tracker.learn.train import TrainConfig, train
from tracker.metrics.clear import MotCounts
from tracker.metrics.hota import HotaCounts, hota_from_counts
from tracker.nets import TrackingNet


@dataclass(eq=False)
class FoldResult:
    """One fold: its held-out sequences' counts and match-net scores after every epoch."""

    held_out: list[str]
    counts: list[dict[str, MotCounts]] = field(default_factory=list)
    hota: list[dict[str, HotaCounts]] = field(default_factory=list)
    match_scores: list[dict[str, np.ndarray]] = field(default_factory=list)
    models: list[TrackingNet] = field(default_factory=list)
    trackers: list[TrackerConfig] = field(default_factory=list)
    seconds: float = 0.0


@dataclass(eq=False)
class CVResult:
    folds: list[FoldResult]
    pairs: dict[str, CandidatePairs]
    classic: dict[str, dict[str, np.ndarray]]

    @property
    def n_epochs(self) -> int:
        return min(len(f.counts) for f in self.folds)

    def epoch_summary(self, epoch: int) -> dict[str, Any]:
        """All folds at the same epoch (0-based)."""
        return {**summarise(c for f in self.folds for c in f.counts[epoch].values()),
                **_hota_summary(c for f in self.folds for c in f.hota[epoch].values())}

    def best_epoch(self) -> int:
        return int(np.argmax([self.epoch_summary(e)["mota"] for e in range(self.n_epochs)]))

    def nested_epochs(self) -> list[int]:
        """Per fold, the epoch best on the other folds (module docstring)."""
        picks = []
        for i in range(len(self.folds)):
            others = [f for j, f in enumerate(self.folds) if j != i]
            if not others:
                picks.append(self.n_epochs - 1)
                continue
            motas = [summarise(c for f in others for c in f.counts[e].values())["mota"]
                     for e in range(self.n_epochs)]
            picks.append(int(np.argmax(motas)))
        return picks

    def nested(self) -> dict[str, Any]:
        """Cross-validated tracking figures with the epoch chosen on the other folds (HOTA
        of all folds' counts together: ``hota``, ``deta``, ``assa``)."""
        picks = self.nested_epochs()
        out = summarise(c for f, e in zip(self.folds, picks, strict=True)
                        for c in f.counts[e].values())
        out.update(_hota_summary(c for f, e in zip(self.folds, picks, strict=True)
                                 for c in f.hota[e].values()))
        out["epochs"] = [e + 1 for e in picks]
        return out

    def fold_rows(self, net: MatchingResult | None) -> list[dict[str, Any]]:
        """Per fold at its nested epoch: its held-out sequences, the epoch, their tracking
        figures (as :meth:`nested`), their number of labelled boxes (``gt``, the devkit's) and
        the match net's error on their candidate pairs at the thresholds chosen leaving each
        sequence out (``net``: :meth:`matching`'s ``match_net``; None without pairs), and how
        many pairs that is."""
        rows = []
        for f, e in zip(self.folds, self.nested_epochs(), strict=True):
            row = {"held_out": list(f.held_out), "epoch": e + 1,
                   **summarise(f.counts[e].values()), **_hota_summary(f.hota[e].values()),
                   "gt": sum(c.n_gt for c in f.counts[e].values())}
            errors = [net.sequence_errors[n] for n in f.held_out
                      if net is not None and n in net.sequence_errors]
            pairs = sum(p for _, p in errors)
            row["matching_error"] = sum(x for x, _ in errors) / pairs if pairs else None
            row["matching_pairs"] = pairs
            rows.append(row)
        return rows

    def matching(self) -> dict[str, MatchingResult]:
        """The matching table over all sequences: the match net scored by its fold's model at
        the nested epoch, thresholds leave-one-sequence-out (:mod:`tracker.learn.matching`);
        empty when fewer than two sequences have candidate pairs (no threshold to choose on
        the others)."""
        positive = {n: p.positive for n, p in self.pairs.items()}
        if sum(len(p) > 0 for p in positive.values()) < 2:
            return {}
        net = {}
        for f, e in zip(self.folds, self.nested_epochs(), strict=True):
            net.update(f.match_scores[e])
        table = {"match_net": leave_one_out_errors(net, positive)}
        table.update({m: leave_one_out_errors(v, positive) for m, v in self.classic.items()})
        return table


def cross_validate(sequences: list[LabelledSequence], config: TrainConfig,
                   folds: list[list[str]],
                   log: Callable[[str], None] | None = None,
                   on_step: Callable[[StepRecord], None] | None = None,
                   keep_models: bool = False) -> CVResult:
    """Train one model per fold and score it on the fold's held-out sequences every epoch
    (``keep_models``: keep a copy of every epoch's model in :attr:`FoldResult.models`)."""
    by_name = {s.name: s for s in sequences}
    unknown = [n for f in folds for n in f if n not in by_name]
    if unknown:
        raise ValueError(f"folds name unknown sequences {unknown}")
    gate = config.tracker.graph
    pairs = {s.name: candidate_pairs(s, gate) for s in sequences}
    classic: dict[str, dict[str, np.ndarray]] = {}
    for s in sequences:
        for method, values in classic_scores(s, pairs[s.name]).items():
            classic.setdefault(method, {})[s.name] = values
    results = []
    for i, held_names in enumerate(folds):
        started = time.perf_counter()
        held = [by_name[n] for n in held_names]
        rest = [s for s in sequences if s.name not in held_names]
        fold = FoldResult(list(held_names))
        label = f"fold {i + 1}/{len(folds)} ({','.join(held_names)})"

        # ``model`` is the epoch's complete model (piecewise: new / end and the link scale
        # fitted; output post-processing fitted: both on the fold's training sequences only),
        # so every epoch can be scored.
        def score_epoch(record: EpochRecord, epoch_model: Callable[[], TrainedModel],
                        fold=fold, held=held, label=label) -> None:
            model = epoch_model()
            cost_model = LearnedCostModel.from_net(model.net)
            tracks = track_sequences(cost_model, held, model.tracker)
            counts, hota = sequence_metrics(held, tracks, config.tracker.cls)
            fold.counts.append(counts)
            fold.hota.append(hota)
            # The match net on the inputs the tracker's final pass gives it: the velocities of
            # this epoch's first pass (the same pairs as ``pairs``).
            fold.match_scores.append({s.name: net_pair_scores(model.net, candidate_pairs(
                s, gate, velocity=first_pass_velocity(s, cost_model, model.tracker)))
                for s in held})
            fold.trackers.append(model.tracker)
            if keep_models:
                fold.models.append(copy.deepcopy(model.net))
            if log is not None:
                m = summarise(counts.values())
                log(f"{label} epoch "
                    f"{record.epoch + 1}: loss {record.mean_loss:.4f}, held-out MOTA "
                    f"{100 * m['mota']:.2f} IDS {m['ids']} FP {m['fp']} FN {m['fn']}")

        train(rest, config, on_step=on_step, on_epoch=score_epoch, select_best=False)
        fold.seconds = time.perf_counter() - started
        results.append(fold)
    return CVResult(results, pairs, classic)


def _hota_summary(counts: Iterable[HotaCounts]) -> dict[str, float]:
    """HOTA, DetA, AssA (fractions) of summed counts."""
    h = hota_from_counts(HotaCounts.combine(counts))
    return {"hota": h.hota, "deta": h.deta, "assa": h.assa}


def fold_spread(rows: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Across folds (:meth:`CVResult.fold_rows`): mean, standard deviation (n - 1), lowest and
    highest of MOTA, HOTA and the matching error, over the folds that have a value: labels of
    the class (MOTA, HOTA: a fold without is -inf and 0) and candidate pairs (the matching
    error)."""
    out = {}
    for key in ("mota", "hota", "matching_error"):
        values = np.array([r[key] for r in rows if r[key] is not None and r["gt"] > 0],
                          np.float64)
        if len(values):
            out[key] = {"mean": float(values.mean()),
                        "sd": float(values.std(ddof=1)) if len(values) > 1 else 0.0,
                        "min": float(values.min()), "max": float(values.max()),
                        "folds": len(values)}
    return out
