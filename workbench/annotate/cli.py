"""``python -m workbench.annotate``: tag failures, correct labels, list, share and export them.

    python -m workbench.annotate [--db PATH] [--data ROOT] COMMAND ...

    add      --seq S (--frame F | --frames A:B) [--track ID | --det K | --link SRC:DST | --gt ID
             | --event EVENT_ID] --tag TAG [--note TEXT] [--results DIR] [--dets DIR]
    correct  --seq S (--frame F | --frames A:B) (--gt ID (--set F=V,... | --delete)
             | --add F=V,...) [--tag label-error] [--note TEXT]
    list     [--seq S] [--frame F] [--tag TAG] [--source auto|human] [--corrections] [--json]
    remove   ID [ID ...]
    export   --format csv|json|label_02 [--out FILE_OR_DIR [--overwrite]] [list's filters]
    import   FILE                       (csv or json written by export; --data rebases rows)
    auto     --results DIR [--dets DIR] [--cls C] [--seqs ...] [thresholds]
    tags     [--add NAME --description TEXT]
    info

Targets: ``--track`` a result track of the run in ``--results``; ``--det K`` the K-th
detection (0-based, file order) of the frame in ``--dets`` (default: the run's detections, else
the data root's ``detections/{sim,pointrcnn}/CLS``); ``--link 3:7`` detection 3 of the previous
frame to detection 7 of ``--frame`` (``118/3:7``: of frame 118); ``--gt`` a label_02 object;
``--event`` an error event id ``SEQ:FRAME:KIND:GT_ID:TRACK_ID`` (as in the report's errors.csv);
``--frames A:B`` alone: the frames A to B-1. ``--track``/``--gt`` with ``--frames``: that object
over those frames. Everything referred to is checked against the data before anything is
written; an unknown tag or reference exits 2 and writes nothing.

The database: ``--db PATH``, else one per data root at
``${XDG_DATA_HOME:-~/.local/share}/mot-workbench/annotations/NAME-HASH.sqlite``
(:func:`workbench.annotate.store.default_db_path`; ``info`` prints it). ``--data`` defaults to
the sample data (``auto``: to the data root of the run's ``config.json``). ``list``, ``export``,
``tags`` and ``info`` never write the database (and read one the user may not write).
``export --out`` writes only a new file or folder, or replaces an earlier export there with
``--overwrite``; anything else there (the database, a label file) is refused before any work.
Terminal output escapes control characters of the stored text (:mod:`.terminal`); csv cells
that a spreadsheet would run as a formula are written with a leading apostrophe, and import
removes it again (:mod:`.exchange`). The subcommands are in :mod:`.commands`. Exit codes as in
:mod:`tracker.cli.common`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from tracker.cli.common import run_command

_FORMATS = ("csv", "json", "label_02")


# ------------------------------------------------------------------------------ the parser
def build_parser() -> argparse.ArgumentParser:
    # --db / --data are accepted before and after the command (SUPPRESS: the later one wins
    # without the subparser resetting what the main parser read).
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--db", type=Path, default=argparse.SUPPRESS,
                        help="annotation database (default: one per data root, see `info`)")
    common.add_argument("--data", type=Path, default=argparse.SUPPRESS,
                        help="data root holding training/ (default: the sample data)")
    parser = argparse.ArgumentParser(prog="python -m workbench.annotate", parents=[common],
                                     description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    add = commands.add_parser("add", parents=[common], help="tag a track, detection, link, GT "
                              "object, error event or frame range")
    _where(add)
    target = add.add_mutually_exclusive_group()
    target.add_argument("--track", type=int, help="result track id (needs --results)")
    target.add_argument("--det", type=int, help="detection index within the frame")
    target.add_argument("--link", help="SRC:DST or SRC_FRAME/SRC:DST detection indices")
    target.add_argument("--gt", type=int, help="label_02 track id")
    target.add_argument("--event", help="error event id SEQ:FRAME:KIND:GT_ID:TRACK_ID")
    add.add_argument("--tag", required=True)
    add.add_argument("--note", default="")
    _run_options(add)

    correct = commands.add_parser("correct", parents=[common],
                                  help="a label correction: change, delete or add a GT box")
    _where(correct)
    correct.add_argument("--gt", type=int, help="the GT object (label_02 track id)")
    what = correct.add_mutually_exclusive_group(required=True)
    what.add_argument("--set", metavar="F=V,...",
                      help="changed fields, e.g. h=1.62,track_id=9 (label_02 column names)")
    what.add_argument("--delete", action="store_true", help="the box is not an object")
    what.add_argument("--add", metavar="F=V,...",
                      help="a missed object: type, track_id, h, w, l, x, y, z, rotation_y "
                           "(the image box and alpha are derived unless given)")
    correct.add_argument("--tag", default="label-error")
    correct.add_argument("--note", default="")

    listing = commands.add_parser("list", parents=[common], help="list annotations")
    _filters(listing)
    listing.add_argument("--json", action="store_true", help="JSON (all fields) instead of a "
                         "table")

    remove = commands.add_parser("remove", parents=[common], help="delete annotations by id")
    remove.add_argument("ids", type=int, nargs="+", metavar="ID")

    export = commands.add_parser("export", parents=[common],
                                 help="csv / json of annotations, or corrected label_02 files")
    export.add_argument("--format", required=True, choices=_FORMATS)
    export.add_argument("--out", type=Path, default=None,
                        help="file (csv, json; default stdout) or folder (label_02: a corrected "
                             "data root, required)")
    export.add_argument("--overwrite", action="store_true",
                        help="replace an earlier export at --out (never any other file or "
                             "folder)")
    _filters(export)

    importing = commands.add_parser("import", parents=[common],
                                    help="add the annotations of an exported csv or json file")
    importing.add_argument("file", type=Path)

    auto = commands.add_parser("auto", parents=[common],
                               help="tag every error event of a run from its conditions")
    auto.add_argument("--results", type=Path, required=True, help="folder of 00NN.txt results")
    auto.add_argument("--dets", type=Path, default=None,
                      help="the run's detections (default: its config.json)")
    auto.add_argument("--cls", default=None, help="class (default: the run's config.json)")
    auto.add_argument("--seqs", default=None, help="comma-separated (default: every result)")
    from workbench.annotate.auto import THRESHOLD_OPTIONS, THRESHOLD_RANGES, AutoTagConfig

    defaults = AutoTagConfig()
    for name, (option, kind, what) in THRESHOLD_OPTIONS.items():
        lo, hi = THRESHOLD_RANGES[name]
        auto.add_argument(option, type=kind, default=getattr(defaults, name), dest=name,
                          help=f"{what} ({lo:g} to {hi:g}; default {getattr(defaults, name):g})")

    tags = commands.add_parser("tags", parents=[common], help="the tag vocabulary")
    tags.add_argument("--add", metavar="NAME", help="add a tag")
    tags.add_argument("--description", default="")

    commands.add_parser("info", parents=[common], help="the database path, schema, counts")
    return parser


def _where(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seq", help="sequence, e.g. 0001 (implied by --event)")
    parser.add_argument("--frame", type=int, help="frame (implied by --event)")
    parser.add_argument("--frames", metavar="A:B", help="frames A to B-1")


def _run_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--results", type=Path, default=None,
                        help="the run the annotation is made on (results folder)")
    parser.add_argument("--model", default=None, help="the run's model (default: its "
                        "config.json)")
    parser.add_argument("--dets", type=Path, default=None, help="detections folder")
    parser.add_argument("--cls", default="Car", help="class of the default detections folder")


def _filters(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seq", default=None)
    parser.add_argument("--frame", type=int, default=None)
    parser.add_argument("--tag", default=None)
    parser.add_argument("--source", choices=("auto", "human"), default=None)
    parser.add_argument("--target", default=None,
                        choices=("track", "det", "link", "gt", "frames", "event"))
    parser.add_argument("--corrections", action="store_true", help="label corrections only")


def main(argv: list[str] | None = None) -> int:
    """Entry point; exit codes as in :mod:`tracker.cli.common`."""
    return run_command(build_parser(), _run, argv)


def _run(args: argparse.Namespace) -> int:
    from workbench.annotate import commands

    return {"add": commands.add, "correct": commands.correct, "list": commands.list_,
            "remove": commands.remove, "export": commands.export, "import": commands.import_,
            "auto": commands.auto, "tags": commands.tags, "info": commands.info,
            }[args.command](args)

