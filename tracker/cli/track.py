"""Track detections of KITTI sequences and write devkit result files.

    python -m tracker.track --data ROOT --dets DIR --out DIR [--seqs 0000,0002] [--cls Car]
        [--solver lp|mcf] [--window N --overlap K] [--model PATH]

``--model`` defaults to the shipped model of the class: the learned model
(``tracker/models/learned_car.npz`` for Car, written by ``python -m tracker.train``; it runs in
numpy, without torch) when one is shipped and the data have its inputs, else the fitted spatial
model (``spatial_car.json``, written by ``python -m tracker.fit``); the command says when it
falls back. A model file holds
the cost model and the tracker settings chosen with it. ``--solver``, ``--window`` and
``--overlap`` override the model file's settings. Results go to ``DIR/00NN.txt`` plus
``DIR/config.json``, the manifest: the effective settings, every result file and sequence, and
where each sequence's frame count came from.

Whole or absent (:mod:`tracker.outputs`): the files are written into a temporary folder beside
``DIR`` and renamed into place when every sequence is done, so an interrupted or failed run
leaves ``DIR`` as it was. A non-empty ``DIR`` is refused unless ``--overwrite``, which replaces
it whole (and only if it holds a ``config.json``, i.e. is an earlier result folder). Tracking
reads the detections, the calibration and the oxts, never the labels.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from tracker.cli.common import class_option, run_command, sequence_names
from tracker.errors import DataError
from tracker.outputs import MANIFEST, WRITER


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m tracker.track",
                                     description=__doc__.split("\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--data", required=True, help="KITTI root holding training/")
    parser.add_argument("--dets", required=True, help="folder of detections, one 00NN.txt each")
    parser.add_argument("--out", required=True, help="folder for the 00NN.txt result files")
    parser.add_argument("--seqs", default=None,
                        help="comma-separated sequences (default: every file in --dets)")
    parser.add_argument("--cls", default="Car", help="class to track (any case)")
    parser.add_argument("--split", default="training")
    parser.add_argument("--solver", choices=("lp", "mcf"), default=None)
    parser.add_argument("--window", type=int, default=None, help="frames per window (0: all)")
    parser.add_argument("--overlap", type=int, default=None, help="frames shared by windows")
    parser.add_argument("--model", default=None,
                        help="model file (default: the shipped learned model of --cls, else "
                             "its fitted spatial model)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace a non-empty --out (an earlier result folder) whole")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point; exit codes as in :mod:`tracker.cli.common`."""
    return run_command(build_parser(), _run, argv)


def _run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from tracker.kitti import write_results
    from tracker.model_io import tracker_settings
    from tracker.outputs import (
        atomic_folder,
        build_manifest,
        check_output_folder,
        frame_entry,
        write_manifest,
    )
    from tracker.sequence import (
        Sequence,
        check_data_root,
        check_dets_dir,
        class_presence,
        sequences_with_detections,
        shown_names,
    )
    from tracker.tracking import Tracker

    cls = class_option(args.cls)
    dets_dir = check_dets_dir(args.dets)
    available = check_data_root(args.data, args.split)
    with_dets = sequences_with_detections(dets_dir, available)
    names = sequence_names(args.seqs, available, hint=with_dets)
    if names is None:
        stems = sorted(p.stem for p in dets_dir.glob("*.txt"))
        names = with_dets
        if not names:
            found = f"its .txt files: {shown_names(stems)}" if stems else "no .txt files"
            raise DataError(f"--dets {dets_dir}: no detection file of a sequence of --data "
                            f"({found}; the data's sequences: {shown_names(available)})")
        ignored = sorted(set(stems) - set(names))
        if ignored:
            print(f"note: ignoring {', '.join(ignored)} in {dets_dir} (no such sequence in "
                  f"--data)", file=sys.stderr)
    out = check_output_folder(args.out, args.overwrite, WRITER)
    sequences = [Sequence(args.data, name, dets_dir, split=args.split) for name in names]
    for seq in sequences:
        if not seq.detections_path.exists():      # (a folder there: the reader says so)
            raise DataError(f"{seq.detections_path}: detection file not found (sequence "
                            f"{seq.name}; detection files of the data's sequences in --dets: "
                            f"{shown_names(with_dets) or 'none'})")
    # Which model runs and why, and whether these detections fit it: one line each (stderr).
    model, config, model_path = tracker_settings(
        cls, args.model, {name: getattr(args, name) for name in ("solver", "window", "overlap")},
        sequences)
    # The result files need no duals and no per-window records (memory: one window).
    tracker = Tracker(model, config, reduced_costs=False, keep_records=False)
    total = sum(s.num_frames for s in sequences)
    n_tracks = 0
    frames: dict[str, dict[str, Any]] = {}
    classes: dict[str, dict[str, int]] = {}
    with atomic_folder(out, args.overwrite, WRITER) as tmp, \
            tqdm(total=total, unit="frame", desc="tracking") as bar:
        for i in range(len(sequences)):
            # Drop each sequence (its cached detections) once tracked: memory stays one
            # sequence's worth, however many are tracked.
            seq, sequences[i] = sequences[i], None
            bar.set_postfix_str(seq.name)
            classes[seq.name] = seq.detections.class_counts()
            result = tracker.track_sequence(seq, progress=bar.update)
            write_results(tmp / f"{seq.name}.txt", result.tracks)
            # A set, not np.unique: numpy 2's unique imports numpy.ma (10 ms of every run).
            n_tracks += len(set(result.tracks.track_id.tolist()))
            frames[seq.name] = frame_entry(seq, config)
        presence = class_presence(classes, cls, dets_dir)     # DataError: none of cls
        write_manifest(tmp, MANIFEST, build_manifest(
            WRITER, config, model, model_path, args.data, dets_dir, names,
            frames))
    for line in presence.notes():
        print(f"note: {line}", file=sys.stderr)
    print(f"wrote {len(names)} result files ({n_tracks} tracks of {presence.headline()}) and "
          f"{MANIFEST} to {out}")
    return 0
