"""Fit the spatial cost model and the tracker settings on labelled KITTI sequences.

    python -m tracker.fit --data ../shared/kitti --dets ../shared/kitti/detections/pointrcnn/Car \\
        --out runs/spatial_car.json [--cls Car] [--seqs ...] [--quick] [--overwrite] [--cv K]

The method is documented in :mod:`tracker.learn.spatial_fit`. Shows a progress bar (stderr) over the
search's settings, then prints the train and leave-one-sequence-out MOTA, the chosen settings
and where the model went. Write under an ignored folder (``runs/``) and copy a model over a
shipped one (``tracker/models/``) only on purpose.

``--cv K`` also cross-validates the whole fit on the learned model's K folds (those of
``python -m tracker.train --cv K``; :func:`tracker.learn.spatial_fit.cross_validate_fit`): the
figure to compare with the learned model's cross-validated MOTA. It is printed and stored in
the model's notes (``cv``); the model itself is fitted on all sequences as without it.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import replace

from tracker.cli.common import run_command, sequence_names
from tracker.errors import DataError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m tracker.fit",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--data", required=True)
    parser.add_argument("--dets", required=True)
    parser.add_argument("--out", required=True, help="model JSON to write")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an existing model file at --out")
    parser.add_argument("--cls", default="Car", help="class (any case)")
    parser.add_argument("--seqs", default=None)
    parser.add_argument("--quick", action="store_true", help="a small grid (for smoke tests)")
    parser.add_argument("--estimate-ego-motion", action="store_true",
                        help="where a sequence has no oxts, compensate the ego-motion estimated "
                             "from its detections (tracker/egomotion.py); the model keeps it")
    parser.add_argument("--cv", type=int, default=0, metavar="K",
                        help="also cross-validate the whole fit over the learned model's K folds")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point; exit codes as in :mod:`tracker.cli.common`."""
    return run_command(build_parser(), _run, argv)


def _run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from tracker.classes import tracked_class
    from tracker.config import TrackerConfig
    from tracker.costs import SpatialCostModel
    from tracker.domain import TrainingData
    from tracker.features import DET_FEATURE_NAMES, LINK_FEATURE_NAMES
    from tracker.graph import GraphConfig
    from tracker.learn import spatial_fit as fit
    from tracker.learn.data import load_sequences
    from tracker.learn.evaluate import summarise
    from tracker.learn.output_settings import OUTPUT_GRID, best_index
    from tracker.model_io import is_model_file, save_model
    from tracker.outputs import check_output_file
    from tracker.sequence import list_sequences

    try:
        cls = tracked_class(args.cls).name
    except ValueError as exc:
        raise DataError(f"--cls: {exc}") from None
    start = time.perf_counter()
    # Before minutes of fitting, not after; only a model file is ever replaced.
    check_output_file(args.out, overwrite=args.overwrite, is_own=is_model_file,
                      what="a model file")
    if args.cv < 0 or args.cv == 1:
        raise DataError(f"--cv {args.cv}: needs at least 2 folds")
    names = sequence_names(args.seqs, list_sequences(args.data))
    sequences = load_sequences(args.data, args.dets, names, cls,
                               estimate_ego_motion=args.estimate_ego_motion)
    names = [s.name for s in sequences]
    config = TrackerConfig(cls=cls, graph=GraphConfig(max_gap=fit.DEFAULT_MAX_GAP),
                           estimate_ego_motion=args.estimate_ego_motion)
    model = fit.fit_cost_model(sequences, replace(config.graph, max_gap=fit.LINK_FIT_MAX_GAP))
    print("fitted det " + ", ".join(f"{n} {w:.3f}" for n, w in zip(
        DET_FEATURE_NAMES, model.det_weights, strict=True))
        + f", bias {model.det_bias:.3f}; link "
        + ", ".join(f"{n} {w:.3f}" for n, w in zip(LINK_FEATURE_NAMES, model.link_weights,
                                                    strict=True))
        + f", bias {model.link_bias:.3f}")
    grid = fit.QUICK_GRID if args.quick else fit.GRID
    total = math.prod(len(values) for values in grid.values())
    with tqdm(total=total, desc=f"fit {cls}", unit="setting", file=sys.stderr) as bar:
        candidates = fit.search(sequences, model, config, grid,
                                progress=lambda done, _: bar.update(done - bar.n))
    best = candidates[best_index(candidates)]
    full = summarise(best.counts.values())
    cv = fit.cross_validate_choice(candidates, names)
    notes = {
        "fitted_on": names, "method": "tracker/learn/spatial_fit.py module docstring",
        "train_mota": full["mota"], "train_ids": full["ids"], "train_fp": full["fp"],
        "train_fn": full["fn"], "loso_cv_mota": cv["mota"], "loso_cv_ids": cv["ids"],
        "candidates": len(candidates),
    }
    if args.cv:
        from tracker.learn.data import default_folds

        folds = default_folds(sequences, args.cv)
        total_cv = len(folds) * total
        with tqdm(total=total_cv, desc=f"cv {cls}", unit="setting", file=sys.stderr) as bar:
            folded = fit.cross_validate_fit(sequences, folds, config, grid,
                                            progress=lambda done, _: bar.update(done - bar.n))
        notes["cv"] = {k: folded[k] for k in ("mota", "motp", "ids", "frag", "fp", "fn",
                                               "folds")}
        print(f"{len(folds)}-fold CV of the whole fit (folds {folds}): MOTA "
              f"{100 * folded['mota']:.2f} % IDS {folded['ids']} FP {folded['fp']} FN "
              f"{folded['fn']}")
    save_model(args.out, best.model, best.tracker, notes,
               TrainingData.of_sequences(sequences, cls))
    model_fields = set(SpatialCostModel.__dataclass_fields__)
    chosen = {k: getattr(best.model if k in model_fields else best.tracker, k) for k in grid}
    chosen |= {k: getattr(best.tracker.postprocess, k)
               for k in (*OUTPUT_GRID, "interpolate_max_gap")}
    print(f"train MOTA {100 * full['mota']:.2f} % (IDS {full['ids']}, FP {full['fp']}, FN "
          f"{full['fn']}); leave-one-sequence-out CV MOTA {100 * cv['mota']:.2f} % (IDS "
          f"{cv['ids']}) over {len(candidates)} candidates, {time.perf_counter() - start:.0f} s")
    print("chosen: " + ", ".join(f"{k} {v}" for k, v in chosen.items()))
    print(f"wrote {args.out}")
    return 0
