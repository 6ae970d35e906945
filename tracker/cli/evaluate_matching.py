"""The paper's matching table: learned match net vs classic affinities on the same pairs.

    python -m tracker.evaluate_matching --data ROOT --dets DIR [--seqs 0000,0002] [--cls Car]
        [--model PATH] [--velocity first-pass|none] [--json]

Candidate pairs, methods and the error are defined in :mod:`tracker.learn.matching`: pairs of
true detections in consecutive frames admitted by the tracker's gate, positive when both show
the same labelled object; every method's threshold is the one best on the *other* sequences.

``--model`` is a learned model file (default: the class's shipped learned model), or a
cross-validation folder of ``python -m tracker.train --cv K`` (``fold_K/model.npz``): then
every sequence is scored by the fold model that was not trained on it. The match net sees
the velocities the tracker's first pass gives each detection with that model and its settings
(what the final pass's links see; ``--velocity none``: no prediction, the first pass's own
inputs). A single model trained on the
scored sequences gives a training error, and the command says so. Without a learned model the
classic affinities are still scored. Prints a table with the counts; ``--json`` prints one
object: method -> error rate (0..1), plus ``positive_error`` / ``negative_error`` per method and
the counts. Crops (for the appearance affinities, where the data have images) are 64 px, or
the side an appearance model was trained on (``--crop-px`` of ``tracker.train``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from tracker.cli.common import class_option, run_command, split_names
from tracker.errors import DataError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m tracker.evaluate_matching",
                                     description=__doc__.split("\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--data", required=True, help="dataset root holding training/")
    parser.add_argument("--dets", required=True, help="folder of detections, one 00NN.txt each")
    parser.add_argument("--seqs", default=None, help="sequences (default: every labelled one)")
    parser.add_argument("--cls", default="Car", help="class (any case)")
    parser.add_argument("--model", default=None,
                        help="learned model file or cross-validation folder (default: the "
                             "shipped learned model)")
    parser.add_argument("--velocity", choices=("first-pass", "none"), default="first-pass",
                        help="the match net's velocity inputs: the tracker's first pass's "
                             "(what its final pass gives the net) or none (the first pass's "
                             "own inputs; the table's protocol before 2026-12-22)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch CPU threads (a model with appearance branches)")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point; exit codes as in :mod:`tracker.cli.common`."""
    return run_command(build_parser(), _run, argv)


def _models(path: Path | None, cls: str) -> tuple[list, str | None]:
    """[(net, trained_on set, its TrackerConfig or None)], and a note (None, or why no / which
    model)."""
    from tracker.costs.learned import LearnedCostModel
    from tracker.model_io import default_model_path, load_model

    if path is not None and path.is_dir():
        files = [d / "model.npz" for d in sorted(path.glob("fold_*"))
                 if (d / "model.npz").is_file()]
        if not files:
            raise DataError(f"{path}: no fold_*/model.npz (a folder written by "
                            f"python -m tracker.train --cv K)")
        paths = files
    else:
        default = default_model_path(cls, learned=True)
        path = path if path is not None else default
        if path is None:
            return [], f"no learned model for class {cls}: classic affinities only"
        paths = [path]
    out = []
    for p in paths:
        model, config = load_model(p)
        if not isinstance(model, LearnedCostModel):
            return [], f"{p} is not a learned model: classic affinities only"
        out.append((model, set(model.notes.get("trained_on", [])), config))
    return out, None


def _run(args: argparse.Namespace) -> int:
    import numpy as np

    from tracker.config import TrackerConfig
    from tracker.graph import GraphConfig
    from tracker.learn.data import first_pass_velocity, load_sequences
    from tracker.learn.matching import matching_table
    from tracker.nets.inputs import DEFAULT_CROP_PX
    from tracker.sequence import check_labelled_inputs

    cls = class_option(args.cls)
    names = check_labelled_inputs(args.data, args.dets, split_names(args.seqs),
                                  "the matching evaluation")
    if len(names) < 2:
        raise DataError(f"the matching evaluation needs at least two sequences (each one's "
                        f"thresholds are chosen on the others), got {', '.join(names)}")
    models, note = _models(Path(args.model) if args.model else None, cls)
    if any(m.backend == "torch" for m, _, _ in models):   # numpy models need no torch
        import torch

        torch.set_num_threads(max(1, args.threads))
    # An appearance model reads crops of the side it was trained on; the classic appearance
    # affinities are then computed on those crops too.
    crop_px = next((m.config.crop_px for m, _, _ in models
                    if "appearance" in m.config.branches), DEFAULT_CROP_PX)
    sequences = load_sequences(args.data, args.dets, names, cls, crop_px)
    gate = next((c.graph for _, _, c in models if c is not None), GraphConfig())
    names = {s.name for s in sequences}
    trained_on_scored = sorted(set().union(*(t for _, t, _ in models)) & names) \
        if len(models) == 1 else []

    def model_for(seq):
        """The model (and its settings) that scores ``seq``: the one model, or the first fold
        model not trained on it."""
        if len(models) == 1:
            return models[0][0], models[0][2]
        fitting = [(m, c) for m, trained, c in models if seq.name not in trained]
        if not fitting:
            raise DataError(f"every fold model was trained on sequence {seq.name}")
        return fitting[0]

    def scores(seq, pairs):
        if len(pairs) == 0:
            return np.zeros(0)
        return model_for(seq)[0].link_theta(pairs.detections, pairs.links).astype(np.float64)

    def velocity(seq):
        model, config = model_for(seq)
        return first_pass_velocity(seq, model, config if config is not None
                                   else TrackerConfig(cls=cls))

    table, counts = matching_table(sequences, gate, scores if models else None,
                                   velocity if args.velocity == "first-pass" else None)
    if args.json:
        out = {method: r.error_rate for method, r in table.items()}
        out["positive_error"] = {m: r.positive_error_rate for m, r in table.items()}
        out["negative_error"] = {m: r.negative_error_rate for m, r in table.items()}
        out["pooled_error"] = {m: r.pooled_error_rate for m, r in table.items()}
        out["thresholds"] = {m: r.thresholds for m, r in table.items()}
        out["counts"] = counts
        out["trained_on_scored_sequences"] = trained_on_scored
        print(json.dumps(out, indent=2, allow_nan=True))
        return 0
    if note:
        print(f"note: {note}", file=sys.stderr)
    if trained_on_scored:
        print(f"note: the model was trained on {', '.join(trained_on_scored)}: its error there "
              f"is a training error (a --cv folder gives held-out errors)", file=sys.stderr)
    print(f"candidate pairs: {counts['pairs']} ({counts['positives']} positive, "
          f"{counts['negatives']} negative) between {counts['true_detections']} true "
          f"detections of {counts['sequences']} sequences; thresholds chosen on the other "
          f"sequences")
    print(f"{'method':24s} {'error %':>8s} {'pos err %':>9s} {'neg err %':>9s} {'errors':>7s}"
          f" {'pooled %':>8s}  each sequence's best threshold")
    for method, r in table.items():
        low, high = r.threshold_spread
        print(f"{method:24s} {100 * r.error_rate:8.2f} {100 * r.positive_error_rate:9.2f} "
              f"{100 * r.negative_error_rate:9.2f} {r.errors:7d} {100 * r.pooled_error_rate:8.2f}"
              f"  {low:.3g} .. {high:.3g}")
    print("pooled: one threshold for all pairs together (ranking without a per-sequence "
          "offset)")
    return 0
