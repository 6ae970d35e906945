"""Fit the spatial cost model and the tracker settings on labelled KITTI sequences.

    python -m tracker.fit --data ../shared/kitti --dets ../shared/kitti/detections/pointrcnn/Car \\
        --out tracker/models/spatial_car.json [--cls Car] [--seqs ...] [--quick]

The method is documented in :mod:`tracker.fit`.
"""

from __future__ import annotations

import argparse
import json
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
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point; exit codes as in :mod:`tracker.cli.common`."""
    return run_command(build_parser(), _run, argv)


def _run(args: argparse.Namespace) -> int:
    from tracker import fit
    from tracker.classes import tracked_class
    from tracker.costs import DET_FEATURE_NAMES, LINK_FEATURE_NAMES
    from tracker.graph import GraphConfig
    from tracker.model_io import is_model_file, save_model
    from tracker.track import TrackerConfig

    try:
        cls = tracked_class(args.cls).name
    except ValueError as exc:
        raise DataError(f"--cls: {exc}") from None
    from tracker.sequence import list_sequences

    start = time.perf_counter()
    from tracker.outputs import check_output_file

    # Before minutes of fitting, not after; only a model file is ever replaced.
    check_output_file(args.out, overwrite=args.overwrite, is_own=is_model_file,
                      what="a model file")
    names = sequence_names(args.seqs, list_sequences(args.data))
    train = fit.load_train(args.data, args.dets, names, cls)
    names = [t.name for t in train]
    config = TrackerConfig(cls=cls, graph=GraphConfig(max_gap=fit.DEFAULT_MAX_GAP))
    model = fit.fit_cost_model(train, replace(config.graph, max_gap=fit.LINK_FIT_MAX_GAP))
    print("fitted det " + ", ".join(f"{n} {w:.3f}" for n, w in zip(
        DET_FEATURE_NAMES, model.det_weights, strict=True))
        + f", bias {model.det_bias:.3f}; link "
        + ", ".join(f"{n} {w:.3f}" for n, w in zip(LINK_FEATURE_NAMES, model.link_weights,
                                                    strict=True))
        + f", bias {model.link_bias:.3f}")
    grid, post_grid = ((fit.QUICK_GRID, fit.QUICK_POST_GRID) if args.quick
                       else (fit.GRID, fit.POST_GRID))
    candidates = fit.search(train, model, config, grid, post_grid)
    best = max(candidates, key=lambda c: c.mota(names))
    full = fit.mota_of(best.counts.values())
    cv = fit.cross_validate(candidates, names)
    notes = {
        "fitted_on": names, "method": "tracker/fit.py module docstring",
        "train_mota": full[0], "train_ids": full[1], "train_fp": full[2], "train_fn": full[3],
        "loso_cv_mota": cv["mota"], "loso_cv_ids": cv["ids"],
        "candidates": len(candidates),
    }
    save_model(args.out, best.model, best.config, notes)
    print(f"train MOTA {100 * full[0]:.2f} % (IDS {full[1]}, FP {full[2]}, FN {full[3]}); "
          f"leave-one-sequence-out CV MOTA {100 * cv['mota']:.2f} % (IDS {cv['ids']}) over "
          f"{len(candidates)} candidates, {time.perf_counter() - start:.0f} s")
    print(f"wrote {args.out}")
    print(json.dumps({k: v for k, v in notes.items() if k != "fitted_on"}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
