"""Train the learned cost model (detection net, match net, new / end) on labelled sequences.

    python -m tracker.train --data ROOT --dets DIR --out runs/NAME [--mode end2end|piecewise]
        [--seqs 0000,0002] [--val-seqs 0020] [--epochs N] [--window F]
        [--resume | --overwrite] [--rrd runs/NAME/train.rrd] [--cv K] [--crop-px 32]
        [--grid-pair concat|difference] [--det-context] [--no-det-grids]

Writes into ``--out``: ``config.json`` (the effective training configuration, data and command),
``checkpoint.pt`` after every epoch (``--resume`` continues from it), ``steps.jsonl`` (one record
per optimiser step) and ``model.npz``, a learned model file (:mod:`tracker.costs.learned`:
numpy arrays and a JSON header, read without torch) that ``python -m tracker.track --model``
reads, with the tracker settings of ``--base-model`` (default: the class's shipped spatial
model) and a note of this command. With ``--val-seqs``, those sequences are tracked after
every epoch (devkit MOTA) and ``model.npz`` holds the best epoch.

``--cv K`` cross-validates instead (:mod:`tracker.learn.cv`): K folds of the sequences, one model
per fold trained on the others, held-out MOTA and matching error after every epoch; writes
``cv.json`` and each fold's model at its chosen epoch (``fold_K/model.npz``, which
``python -m tracker.evaluate_matching --model runs/NAME`` accepts).

The run folder follows the writer rule of :mod:`tracker.outputs`, checked before anything is
loaded: a new or empty folder is trained into; a non-empty folder this command did not write
(no stamp of ``tracker.train``: a ``tracker.track`` results folder, anything else) is refused,
and so is one holding entries it did not write; a run of this command is refused unless
``--resume`` (continue from its ``checkpoint.pt``, which must exist) or ``--overwrite``
(replace it whole: its entries are removed once the data are loaded and checked, just before
the new run writes). The folder is stamped when training starts, with every name it will
write, and again after every epoch, so an interrupted run is still recognised as this
command's (and ``--resume`` continues it).

``--rrd PATH`` logs the training to a Rerun recording through the workbench's training observer
(an entry point of group ``mot_workbench.training_observers``; the core never imports rerun).
Inside ``--out`` it is one of the run's entries; elsewhere an existing file is replaced only
when it is a recording and ``--overwrite`` or ``--resume`` is given.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from tracker.cli.common import class_option, run_command, split_names
from tracker.errors import DataError, check_int, check_number
from tracker.outputs import STAMP

OBSERVER_GROUP = "mot_workbench.training_observers"
WRITER = "python -m tracker.train"
CHECKPOINT = "checkpoint.pt"
#: What a training run writes into its folder (the checkpoint through a ``.tmp`` sibling);
#: a cross-validation writes CV_ENTRIES and one ``fold_K`` folder per fold.
RUN_ENTRIES = ("config.json", CHECKPOINT, "checkpoint.tmp", "steps.jsonl", "model.npz")
CV_ENTRIES = ("config.json", "cv.json")
#: The range of each training option: (TrainConfig field, lowest, highest), checked before any
#: work (the optimiser's own check is an internal error; a stride of 0 never moves).
OPTION_RANGES: dict[str, tuple[str, float, float]] = {
    "epochs": ("epochs", 0, 10_000), "window": ("window", 2, 2_000),
    "stride": ("stride", 1, 2_000), "batch": ("batch_windows", 1, 10_000),
    "lr": ("lr", 0.0, 10.0), "weight_decay": ("weight_decay", 0.0, 1.0),
    "seed": ("seed", 0, 2**63 - 1), "pretrain_epochs": ("pretrain_epochs", 0, 10_000),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m tracker.train",
                                     description=__doc__.split("\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--data", required=True, help="dataset root holding training/")
    parser.add_argument("--dets", required=True,
                        help="folder of detections, one 00NN.txt each")
    parser.add_argument("--out", required=True,
                        help="run folder: checkpoints, model, config")
    parser.add_argument("--seqs", default=None,
                        help="training sequences (default: every labelled one with detections)")
    parser.add_argument("--val-seqs", default=None,
                        help="validation sequences (tracked after every epoch; never trained)")
    parser.add_argument("--cls", default="Car", help="class (any case)")
    parser.add_argument("--mode", choices=("end2end", "piecewise"), default="end2end")
    parser.add_argument("--epochs", type=int, default=None)
    parser.add_argument("--window", type=int, default=None, help="frames per training window")
    parser.add_argument("--stride", type=int, default=None, help="frames between windows")
    parser.add_argument("--batch", type=int, default=None, help="windows per step")
    parser.add_argument("--lr", type=float, default=None)
    parser.add_argument("--weight-decay", type=float, default=None)
    parser.add_argument("--pretrain-epochs", type=int, default=None,
                        help="end2end: piecewise (BCE) epochs before the hinge takes over")
    parser.add_argument("--task-weights", default=None,
                        help="det,link,new_end weights of the Hamming task loss")
    parser.add_argument("--velocity-modes", default=None, metavar="MODES",
                        help="link-feature settings of the training windows, comma-separated "
                             "(none, gt, tracker: tracker.learn.data; default none,gt)")
    parser.add_argument("--branches", default=None,
                        help="network branches (geometry,bev,frontal,appearance); those whose "
                             "inputs the data lack are dropped")
    parser.add_argument("--crop-px", type=int, default=None,
                        help="side of the appearance branches' image crops in pixels "
                             "(default: the net's, 64 for the small trunk)")
    parser.add_argument("--grid-pair", choices=("concat", "difference"), default=None,
                        help="how the match net's BEV / frontal branches combine a link's two "
                             "grids (tracker.nets.config.GRID_PAIRS; default concat, the "
                             "paper's)")
    parser.add_argument("--det-context", action="store_true",
                        help="the detection net also reads each detection's support in the "
                             "frames around it (tracker.nets.inputs.NET_DET_CONTEXT_NAMES)")
    parser.add_argument("--no-det-grids", action="store_true",
                        help="the BEV / frontal-view branches in the match net only, not in the "
                             "detection net (tracker.nets.config.NetConfig.det_grids)")
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--base-model", default=None,
                        help="model file whose tracker settings the learned model uses "
                             "(default: the class's shipped spatial model)")
    parser.add_argument("--max-gap", type=int, default=None, metavar="K",
                        help="longest link in frames (both passes; gaps filled up to it; "
                             "windows overlap at least this much), instead of the base model's")
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in --out from its checkpoint.pt")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the run in --out (an earlier run of this command) whole")
    parser.add_argument("--rrd", default=None, help="also log the training to this .rrd")
    parser.add_argument("--cv", type=int, default=0, metavar="K",
                        help="cross-validate over K folds instead of training one model")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch CPU threads (the nets are small: one is fastest)")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point; exit codes as in :mod:`tracker.cli.common`."""
    return run_command(build_parser(), _run, argv, blas_threads=None)


def load_observer(name: str, path: str) -> Any:
    """The training observer ``name`` of the entry point group, made for ``path``."""
    from importlib.metadata import entry_points

    found = [ep for ep in entry_points(group=OBSERVER_GROUP) if ep.name == name]
    if not found:
        raise DataError(f"--rrd needs the workbench's training observer (entry point {name!r} "
                        f"in group {OBSERVER_GROUP!r}), which is not installed: install the "
                        f"workbench (pip install -e . in the repository)")
    try:
        factory = found[0].load()
    except ImportError as exc:
        raise DataError(f"--rrd: the training observer failed to load ({exc})") from None
    return factory(path)


def training_config(args: argparse.Namespace, cls: str):
    from tracker.classes import tracked_class
    from tracker.config import TrackerConfig
    from tracker.learn.train import TrainConfig
    from tracker.model_io import load_model
    from tracker.nets import NetConfig
    from tracker.nets.config import MAX_CROP_PX, MIN_CROP_PX

    base = args.base_model or tracked_class(cls).spatial_model_path
    _, tracker = load_model(base)
    tracker = replace(tracker or TrackerConfig(), cls=cls)
    if args.max_gap is not None:
        if args.max_gap < 1:
            raise DataError(f"--max-gap {args.max_gap}: must be at least 1")
        # Windows (long sequences) must overlap by a link's length to stitch across it.
        tracker = replace(tracker, graph=replace(tracker.graph, max_gap=args.max_gap),
                          first_pass_max_gap=args.max_gap,
                          postprocess=replace(tracker.postprocess,
                                              interpolate_max_gap=args.max_gap),
                          overlap=max(tracker.overlap, args.max_gap))
    changes: dict[str, Any] = {"mode": args.mode, "tracker": tracker}
    for option, (name, low, high) in OPTION_RANGES.items():
        value = getattr(args, option)
        if value is None:
            continue
        flag = f"--{option.replace('_', '-')}"
        try:
            if isinstance(low, int):
                check_int(flag, value, low, high)
            else:
                check_number(flag, value, low, maximum=high, positive=option == "lr")
        except DataError as exc:
            raise DataError(f"{exc} (range {low}..{high})") from None
        changes[name] = value
    if args.task_weights:
        try:
            weights = tuple(float(x) for x in args.task_weights.split(","))
            if len(weights) != 3:
                raise ValueError
            for name, weight in zip(("det", "link", "new_end"), weights, strict=True):
                check_number(f"--task-weights {name}", weight, 0, maximum=1e3)
        except DataError as exc:
            raise DataError(f"{exc} (range 0..1000)") from None
        except ValueError:
            raise DataError(f"--task-weights {args.task_weights!r}: three numbers "
                            f"(det,link,new_end)") from None
        changes["task_weights"] = weights
    if args.velocity_modes:
        from tracker.learn.data import ALL_VELOCITY_MODES

        modes = tuple(split_names(args.velocity_modes) or ())
        unknown = [m for m in modes if m not in ALL_VELOCITY_MODES]
        if not modes or unknown or len(set(modes)) != len(modes):
            raise DataError(f"--velocity-modes {args.velocity_modes!r}: distinct modes of "
                            f"{', '.join(ALL_VELOCITY_MODES)}")
        changes["velocity_modes"] = modes
    try:
        net = NetConfig()
        if args.branches:
            net = replace(net, branches=tuple(split_names(args.branches)))
        if args.crop_px is not None:
            check_int("--crop-px", args.crop_px, MIN_CROP_PX, MAX_CROP_PX)
            net = replace(net, crop_px=args.crop_px)
        if args.grid_pair is not None:
            net = replace(net, grid_pair=args.grid_pair)
        if args.det_context:
            net = replace(net, det_context=True)
        if args.no_det_grids:
            net = replace(net, det_grids=False)
        return TrainConfig(net=net, **changes), str(base)
    except ValueError as exc:
        raise DataError(str(exc)) from None


def _run(args: argparse.Namespace) -> int:
    from tracker.outputs import write_manifest, write_stamp
    from tracker.sequence import check_labelled_inputs

    cls = class_option(args.cls)
    out, planned = run_folder(args)                 # refused before any work
    names = split_names(args.seqs)
    val_names = split_names(args.val_seqs) or []
    overlap = sorted(set(names or []) & set(val_names))
    if overlap:
        raise DataError(f"--seqs and --val-seqs share {', '.join(overlap)}")
    val_names = check_labelled_inputs(args.data, args.dets, val_names, "training",
                                      option="--val-seqs") if val_names else []
    names = check_labelled_inputs(args.data, args.dets, names, "training")
    if args.seqs is None:
        names = [n for n in names if n not in val_names]
        if not names:
            raise DataError(f"--val-seqs {args.val_seqs}: takes every labelled sequence with "
                            f"detections; none is left to train on (pass --seqs)")
    import torch
    from tqdm import tqdm

    from tracker.learn.data import load_sequences

    torch.set_num_threads(max(1, args.threads))
    config, base = training_config(args, cls)
    wants_images = "appearance" in config.net.branches
    crop_px = config.net.crop_px if wants_images else None
    sequences = load_sequences(args.data, args.dets, names, cls, crop_px)
    validation = load_sequences(args.data, args.dets, val_names, cls, crop_px) \
        if val_names else []
    check_detections(sequences + validation if args.cv else sequences, cls, args.dets)
    command = "python -m tracker.train " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    effective = {"train": config.to_dict(), "data": str(args.data), "dets": str(args.dets),
                 "sequences": [s.name for s in sequences],
                 "validation": [s.name for s in validation], "base_model": base,
                 "command": command}
    # Everything is checked: the run starts writing (an earlier run goes with --overwrite).
    if args.overwrite:
        clear_run(out)
    out.mkdir(parents=True, exist_ok=True)
    write_stamp(out, WRITER, planned)
    write_manifest(out, "config.json", effective)
    observer = load_observer("rrd", args.rrd) if args.rrd else None
    if observer is not None and not validation and not args.cv:
        print("note: --rrd without --val-seqs logs the losses and new / end only (the "
              "validation window and matching error need validation sequences)",
              file=sys.stderr)
    try:
        if args.cv:
            from tracker.cli.train_cv import cross_validate_run

            code = cross_validate_run(sequences + validation, config, out, args.cv, effective,
                                      observer)
        else:
            code = _train(sequences, validation, config, out, args.resume, effective,
                          observer, tqdm, lambda: write_stamp(out, WRITER, planned))
    finally:
        if observer is not None:
            observer.close()
            print(f"training recording: {args.rrd}")
    write_stamp(out, WRITER)                        # what the run holds now
    return code


def run_folder(args: argparse.Namespace) -> tuple[Path, list[str]]:
    """The run folder (absolute) and the entries this run will write there, checked by the
    rule of the module docstring before any work; DataError otherwise (and for an ``--rrd``
    outside the folder that may not be written)."""
    from tracker.outputs import check_output_file, check_output_folder

    if args.resume and args.overwrite:
        raise DataError("--resume continues the run in --out and --overwrite replaces it: "
                        "pass one of them")
    if args.resume and args.cv:
        raise DataError("--resume continues one training run; a cross-validation (--cv) "
                        "keeps no checkpoint to continue from")
    if args.cv < 0 or args.cv == 1:
        raise DataError(f"--cv {args.cv}: needs at least 2 folds")
    out = Path(os.path.abspath(args.out))
    planned = list(CV_ENTRIES) + [f"fold_{k + 1}" for k in range(args.cv)] if args.cv \
        else list(RUN_ENTRIES)
    # Our own earlier run is accepted here (overwrite=True): --resume or --overwrite decides.
    check_output_folder(out, True, WRITER)
    earlier = out.is_dir() and any(p.name != STAMP for p in out.iterdir())
    if args.resume and not (out / CHECKPOINT).is_file():
        start = "pass --overwrite instead to start the run again" if earlier else \
            "train without --resume to start the run"
        raise DataError(f"--resume: {out / CHECKPOINT} not found, so there is nothing to "
                        f"continue; {start}")
    if earlier and not (args.resume or args.overwrite):
        raise DataError(f"--out {out}: holds an earlier run of {WRITER}; pass --resume to "
                        f"continue it, --overwrite to replace it whole, or choose another folder")
    if args.rrd:
        rrd = Path(os.path.abspath(args.rrd))
        if rrd.parent == out:
            planned.append(rrd.name)
        elif out in rrd.parents:
            raise DataError(f"--rrd {rrd}: inside a subfolder of --out; put it in --out "
                            f"itself or outside it")
        else:
            check_output_file(rrd, "--rrd", overwrite=args.overwrite or args.resume,
                              is_own=is_recording, what="a Rerun recording")
    return out, planned


def is_recording(path: Path) -> bool:
    """Whether ``path`` starts with rerun's file magic (``RRF2``): a recording --rrd may
    replace."""
    with open(path, "rb") as f:
        return f.read(4) == b"RRF2"


def clear_run(out: Path) -> None:
    """Remove an earlier run of this command from ``out`` (--overwrite): the entries its stamp
    lists (checked by :func:`run_folder`: nothing else is there)."""
    import shutil

    from tracker.outputs import read_stamp, remove_entry

    stamp = read_stamp(out) if out.is_dir() else None
    for name in (stamp or {}).get("entries", []):
        entry = out / name
        if entry.parent == out and (entry.exists() or entry.is_symlink()):
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            else:
                remove_entry(entry)


def check_detections(sequences: list, cls: str, dets: str | Path) -> None:
    """DataError when no sequence has the two detections of ``cls`` a training window needs
    (empty detection files, or files of another class), naming the files and what they hold;
    a note for each sequence without any, when others have some."""
    from tracker.sequence import Sequence, class_presence

    if all(len(s.detections) >= 2 for s in sequences):
        return
    # Only now are the files read again, for the classes they hold (small: a few hundred kB).
    classes = {s.name: Sequence(s.root, s.name, s.dets_dir).detections.class_counts()
               for s in sequences}
    presence = class_presence(classes, cls, dets)      # DataError: none of cls
    if not any(len(s.detections) >= 2 for s in sequences):
        raise DataError(f"--dets {dets}: {presence.headline()} in {len(sequences)} training "
                        f"sequence(s): a training window needs two in one sequence")
    for line in presence.notes():
        print(f"note: {line}", file=sys.stderr)


def _train(sequences, validation, config, out: Path, resume: bool, effective: dict,
           observer, tqdm, stamp) -> int:
    from tracker.costs.learned import save_learned_model
    from tracker.domain import TrainingData
    from tracker.learn.train import train

    started = time.perf_counter()
    steps_path = out / "steps.jsonl"
    with tqdm(unit="step", desc=f"train {config.mode}") as bar, \
            steps_path.open("a" if resume else "w") as steps_file:
        def on_step(record) -> None:
            steps_file.write(json.dumps(record.to_json()) + "\n")
            if observer is not None:
                observer.on_step(record)

        def on_progress(step: int, total: int, loss: float) -> None:
            bar.total, bar.n = total, step
            bar.set_postfix(loss=f"{loss:.4f}")
            bar.refresh()

        def on_epoch(record, epoch_model) -> None:      # the epoch's model is not needed
            if record.val is not None:
                v = record.val
                tqdm.write(f"epoch {record.epoch + 1}: loss {record.mean_loss:.4f}; validation "
                           f"MOTA {100 * v['mota']:.2f} % IDS {v['ids']} FP {v['fp']} FN "
                           f"{v['fn']}, matching error {100 * v['matching_error']:.2f} %")
            if observer is not None:
                observer.on_epoch(record)
            stamp()

        result = train(sequences, config, validation or None, on_step=on_step,
                       on_epoch=on_epoch, checkpoint_dir=out, resume=resume,
                       progress=on_progress)
    notes = {"trained_on": [s.name for s in sequences], "validation": effective["validation"],
             "best_epoch": None if result.best_epoch is None else result.best_epoch + 1,
             "mode": config.mode, "command": effective["command"], "data": effective["data"],
             "dets": effective["dets"], "train_seconds": round(time.perf_counter() - started, 1),
             "theta_new": float(result.net.theta_new.detach()),
             "theta_end": float(result.net.theta_end.detach())}
    if result.epochs and result.epochs[-1].val is not None:
        notes["validation_by_epoch"] = [e.val for e in result.epochs]
    training = TrainingData.of_sequences(sequences, config.tracker.cls)
    save_learned_model(out / "model.npz", result.net, result.tracker.to_dict(), notes,
                       training.to_dict())
    # The record's rank of theta_det with the score, of the model as saved (the domain check's
    # reference for this model: tracker/domain.py).
    training = replace(training, theta_rank=training_rank(out / "model.npz", sequences))
    save_learned_model(out / "model.npz", result.net, result.tracker.to_dict(), notes,
                       training.to_dict())
    print(f"wrote {out / 'model.npz'}, {out / 'checkpoint.pt'}, {out / 'steps.jsonl'} and "
          f"{out / 'config.json'}")
    return 0


def training_rank(path: Path, sequences) -> float | None:
    """The saved model's rank correlation of theta_det with the score over its training
    sequences (:class:`tracker.learn.data.LabelledSequence`)."""
    from tracker.domain import detection_sample, rank_correlation
    from tracker.model_io import load_model

    model, _ = load_model(path)
    scores, _, theta = detection_sample(model, ((s.detections, s.sensors) for s in sequences))
    rank = rank_correlation(theta, scores)
    return None if rank is None else round(float(rank), 4)
