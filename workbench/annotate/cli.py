"""``python -m workbench.annotate``: tag failures, correct labels, list, share and export them.

    python -m workbench.annotate [--db PATH] [--data ROOT] COMMAND ...

    add      --seq S (--frame F | --frames A:B) [--track ID | --det K | --link SRC:DST | --gt ID
             | --event EVENT_ID] --tag TAG [--note TEXT] [--results DIR] [--dets DIR]
    correct  --seq S (--frame F | --frames A:B) (--gt ID (--set F=V,... | --delete)
             | --add F=V,...) [--tag label-error] [--note TEXT]
    list     [--seq S] [--frame F] [--tag TAG] [--source auto|human] [--corrections] [--json]
    remove   ID [ID ...]
    export   --format csv|json|label_02 [--out FILE_OR_DIR] [list's filters]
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
``tags`` and ``info`` never write the database. Exit codes as in :mod:`tracker.cli.common`.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import re
import sys
from pathlib import Path

from tracker.cli.common import run_command, split_names
from tracker.errors import DataError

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
    from workbench.annotate.auto import AutoTagConfig

    defaults = AutoTagConfig()
    auto.add_argument("--occlusion-min", type=int, default=defaults.occlusion_min)
    auto.add_argument("--truncation-min", type=float, default=defaults.truncation_min)
    auto.add_argument("--distance-min", type=float, default=defaults.distance_min_m,
                      help="metres")
    auto.add_argument("--dark-max", type=float, default=defaults.dark_max,
                      help="mean grey level 0-255")
    auto.add_argument("--det-iou", type=float, default=defaults.detection_iou,
                      help="a GT box with no detection this close is a detector miss")
    auto.add_argument("--fp-iou-max", type=float, default=defaults.fp_gt_iou_max,
                      help="an FP this far from every GT box is a detector false positive")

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
    return {"add": _add, "correct": _correct, "list": _list, "remove": _remove,
            "export": _export, "import": _import, "auto": _auto, "tags": _tags,
            "info": _info}[args.command](args)


# ------------------------------------------------------------------------------ helpers
def data_root(args: argparse.Namespace) -> Path:
    """``--data``, else the sample data root (not rendered here: the replay does that)."""
    root = getattr(args, "data", None)
    if root is not None:
        return Path(root).expanduser().resolve()
    from workbench.sim.sample_data import default_root

    return default_root().resolve()


def db_path(args: argparse.Namespace, root: Path | None = None) -> Path:
    """``--db``, else the default database of ``root`` (default: :func:`data_root`)."""
    from workbench.annotate.store import default_db_path

    db = getattr(args, "db", None)
    if db is not None:
        return Path(db).expanduser()
    return default_db_path(root if root is not None else data_root(args))


def _index(root: Path):
    from workbench.annotate.references import DataIndex

    try:
        return DataIndex(root)
    except DataError:
        hint = "" if root.is_dir() else " (the sample data is rendered by the first " \
            "`python -m workbench.replay`; or pass --data ROOT)"
        raise DataError(f"--data {root}: not a data root (no training/ folder){hint}") from None


def _frames(args: argparse.Namespace) -> tuple[int | None, int | None]:
    from workbench.annotate.references import parse_range

    if args.frames is not None:
        if args.frame is not None:
            raise DataError("give --frame F or --frames A:B, not both")
        return parse_range(args.frames)
    return args.frame, None


def _run_config(results: Path | None) -> dict:
    if results is None:
        return {}
    if not results.is_dir():
        raise DataError(f"--results {results}: not a folder of result files")
    from tracker.outputs import load_manifest

    return load_manifest(results)


def _default_dets(root: Path, args: argparse.Namespace, run: dict) -> Path | None:
    if args.dets is not None:
        return args.dets.expanduser().resolve()
    if run.get("dets"):
        return Path(run["dets"]).resolve()
    from tracker.classes import kitti_class
    from workbench.analysis.run import default_detections

    cls = kitti_class(args.cls) or args.cls
    found = default_detections(root, cls)
    return found.resolve() if found is not None else None


#: The command-line option of each annotation field, for messages.
_OPTIONS = {"seq": "--seq", "frame": "--frame", "frame_stop": "--frames", "gt_id": "--gt",
            "track_id": "--track", "det": "--det", "link_src": "--link", "link_dst": "--link",
            "link_src_frame": "--link", "event_id": "--event", "results": "--results",
            "dets": "--dets"}


def _refuse(exc: DataError) -> DataError:
    if str(exc).startswith("annotation refused"):
        return exc
    text = re.sub(r"^field (\w+):", lambda m: f"field {m[1]} ({_OPTIONS[m[1]]}):"
                  if m[1] in _OPTIONS else m[0], str(exc))
    return DataError(f"annotation refused, nothing written: {text}")


def _store_and_add(path: Path, annotations: list, index) -> list:
    """Check tags and references (read-only), then write everything in one transaction."""
    from workbench.annotate.references import check_annotation
    from workbench.annotate.store import AnnotationStore

    with AnnotationStore(path, readonly=True) as store:
        for a in annotations:
            try:
                store.check_tag(a.tag)
            except DataError as exc:
                raise _refuse(exc) from None
    for a in annotations:
        try:
            check_annotation(index, a)
        except DataError as exc:
            raise _refuse(exc) from None
    with AnnotationStore(path) as store:
        return store.add(annotations)


def _describe(a) -> str:
    """``0000 frame 12 track 5 #occlusion (human, alice)``."""
    frames = f"frame {a.frame}" if a.frame_stop is None else f"frames {a.frame}:{a.frame_stop}"
    target = "" if a.target == "frames" else " " + a.describe_target().split(" @ ")[0]
    return f"{a.seq} {frames}{target} #{a.tag} ({a.source}, {a.author})"


# ------------------------------------------------------------------------------ commands
def _add(args: argparse.Namespace) -> int:
    root = data_root(args)
    index = _index(root)
    try:
        annotation = _annotation_to_add(args, root)
    except DataError as exc:
        raise _refuse(exc) from None
    path = db_path(args, root)
    (stored,) = _store_and_add(path, [annotation], index)
    print(f"added {stored.id}: {_describe(stored)} to {path}")
    return 0


def _annotation_to_add(args: argparse.Namespace, root: Path):
    from workbench.annotate.references import parse_event_id, parse_link
    from workbench.annotate.store import Annotation

    frame, frame_stop = _frames(args)
    seq = args.seq
    fields: dict = {}
    if args.event is not None:
        key = parse_event_id(args.event)
        if seq is not None and seq != key.seq or frame is not None and frame != key.frame:
            raise DataError(f"--event {args.event}: not in --seq {seq} --frame {frame}")
        seq, frame = key.seq, key.frame
        fields = {"target": "event", "event_id": str(key)}
        if frame_stop is not None:
            raise DataError("--event is on one frame (no --frames)")
    if seq is None:
        raise DataError("--seq is required (or --event)")
    if frame is None:
        raise DataError("--frame F or --frames A:B is required")
    run = _run_config(args.results)
    results = str(args.results.resolve()) if args.results is not None else None
    model = args.model or run.get("model_path")
    dets = None
    if args.track is not None:
        fields = {"target": "track", "track_id": args.track}
    elif args.det is not None or args.link is not None:
        found = _default_dets(root, args, run)
        dets = str(found) if found is not None else None
        if args.det is not None:
            fields = {"target": "det", "det": args.det}
        else:
            src_frame, src, dst = parse_link(args.link, frame)
            fields = {"target": "link", "link_src_frame": src_frame, "link_src": src,
                      "link_dst": dst}
    elif args.gt is not None:
        fields = {"target": "gt", "gt_id": args.gt}
    elif not fields:
        if frame_stop is None:
            raise DataError("nothing to tag: give --track, --det, --link, --gt, --event, or a "
                            "frame range --frames A:B")
        fields = {"target": "frames"}
    return Annotation(data_root=str(root), seq=seq, frame=frame, frame_stop=frame_stop,
                      tag=args.tag, note=args.note, source="human", results=results,
                      model=model, dets=dets, **fields)


def _correct(args: argparse.Namespace) -> int:
    from workbench.annotate.corrections import complete_added_fields, parse_fields
    from workbench.annotate.store import Annotation, canonical_correction

    root = data_root(args)
    index = _index(root)
    try:
        frame, frame_stop = _frames(args)
        if args.seq is None or frame is None:
            raise DataError("--seq and --frame F (or --frames A:B) are required")
        index.check_sequence(args.seq)
        if args.add is not None:
            fields = parse_fields(args.add)
            fields = complete_added_fields(fields, root / "training" / "calib" /
                                           f"{args.seq}.txt")
            gt_id = int(fields["track_id"])
            if args.gt is not None and args.gt != gt_id:
                raise DataError(f"--gt {args.gt} differs from the added box's track_id {gt_id}")
            correction = {"op": "add", "fields": fields}
        else:
            if args.gt is None:
                raise DataError("--gt ID is required with --set / --delete")
            gt_id = args.gt
            correction = ({"op": "delete"} if args.delete
                          else {"op": "modify", "fields": parse_fields(args.set)})
    except DataError as exc:
        raise _refuse(exc) from None
    annotation = Annotation(data_root=str(root), seq=args.seq, frame=frame,
                            frame_stop=frame_stop, target="gt", gt_id=gt_id, tag=args.tag,
                            note=args.note, source="human",
                            correction=canonical_correction(correction))
    path = db_path(args, root)
    (stored,) = _store_and_add(path, [annotation], index)
    print(f"added {stored.id}: {_describe(stored)} correction {correction['op']} to {path}")
    return 0


def _filters_of(args: argparse.Namespace) -> dict:
    # An explicit --data filters to that data root; a default one only picks the database.
    explicit_root = str(data_root(args)) if getattr(args, "data", None) is not None else None
    return {"seq": args.seq, "tag": args.tag, "source": args.source, "frame": args.frame,
            "target": args.target, "corrections_only": args.corrections,
            "data_root": explicit_root}


def _query(args: argparse.Namespace):
    from workbench.annotate.store import AnnotationStore

    path = db_path(args)
    with AnnotationStore(path, readonly=True) as store:
        return path, store.query(**_filters_of(args))


_LIST_COLUMNS = ("id", "seq", "tag", "source", "author", "created_utc", "note", "correction")


def _list(args: argparse.Namespace) -> int:
    from workbench.annotate.store import TARGET_COLUMNS, AnnotationStore, describe_target

    path = db_path(args)
    out = sys.stdout
    with AnnotationStore(path, readonly=True) as store:
        if args.json:           # one object per line, encoded by SQLite
            rows = store.query_json(**_filters_of(args))
            out.write("[\n" + ",\n".join(rows) + "\n]\n" if rows else "[]\n")
            return 0
        rows = store.query_columns(_LIST_COLUMNS + TARGET_COLUMNS, **_filters_of(args))
    if not rows:
        exists = "" if path.is_file() else " (the database does not exist yet)"
        print(f"no annotations in {path}{exists}", file=sys.stderr)
        return 0
    lines = [f"{'id':>6}  {'seq':<4}  {'frame':<9}  {'target':<26}  {'tag':<23}  "
             f"{'source':<6}  {'author':<10}  {'created':<10}  note"]
    n = len(_LIST_COLUMNS)
    for row in rows:
        id_, seq, tag, source, author, created, note, correction = row[:n]
        frame, frame_stop = row[n + 1], row[n + 2]
        frames = str(frame) if frame_stop is None else f"{frame}:{frame_stop}"
        target = describe_target(*row[n:]).split(" @ ")[0]
        if correction is not None:
            target += f" [{json.loads(correction)['op']}]"
        lines.append(f"{id_:>6}  {seq:<4}  {frames:<9}  {target:<26}  {tag:<23}  "
                     f"{source:<6}  {author[:10]:<10}  {created[:10]:<10}  {note}")
    out.write("\n".join(lines) + "\n")
    print(f"{len(rows)} annotations in {path}", file=sys.stderr)
    return 0


def _remove(args: argparse.Namespace) -> int:
    from workbench.annotate.store import AnnotationStore

    path = db_path(args)
    if not path.is_file():
        raise DataError(f"{path}: no annotation database here (nothing to remove)")
    with AnnotationStore(path) as store:
        removed = store.remove(args.ids)
    for a in removed:
        print(f"removed {a.id}: {_describe(a)}")
    return 0


def write_csv(rows, out) -> None:
    from workbench.annotate.store import EXPORT_COLUMNS

    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(EXPORT_COLUMNS)
    for a in rows:
        writer.writerow(["" if getattr(a, c) is None else getattr(a, c) for c in EXPORT_COLUMNS])


def write_json(rows, out) -> None:
    from workbench.annotate.store import EXPORT_COLUMNS, SCHEMA_VERSION

    header = json.dumps({"format": "mot-workbench-annotations",
                         "schema_version": SCHEMA_VERSION})[:-1]
    body = ",\n".join(json.dumps({c: getattr(a, c) for c in EXPORT_COLUMNS}) for a in rows)
    out.write(f"{header}, \"annotations\": [\n{body}\n]}}\n")


def _export(args: argparse.Namespace) -> int:
    path, rows = _query(args)
    if args.format == "label_02":
        from workbench.annotate.corrections import export_label_02

        if args.out is None:
            raise DataError("--format label_02 needs --out DIR (a corrected data root)")
        summary = export_label_02(data_root(args), [a for a in rows if a.correction],
                                  args.out, database=path)
        for warning in summary.warnings:
            print(f"warning: {warning}", file=sys.stderr)
        print(f"wrote corrected labels to {summary.out} ({summary.applied} corrections in "
              f"sequences {', '.join(summary.corrected_sequences) or 'none'}); evaluate with: "
              f"python -m tracker.evaluate --data {summary.out} --results DIR")
        return 0
    writer = write_csv if args.format == "csv" else write_json
    if args.out is None:
        writer(rows, sys.stdout)
        return 0
    text = io.StringIO()
    writer(rows, text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text.getvalue())
    print(f"wrote {len(rows)} annotations to {args.out}")
    return 0


def read_annotations(path: Path) -> list[tuple[str, dict]]:
    """(where, row) pairs of an exported csv or json file; ``where`` names file and row."""
    if not path.is_file():
        raise DataError(f"{path}: file not found")
    text = path.read_text(encoding="utf-8")
    is_json = path.suffix.lower() == ".json" or text.lstrip()[:1] in ("{", "[")
    if is_json:
        try:
            payload = json.loads(text)
        except json.JSONDecodeError as exc:
            raise DataError(f"{path}:{exc.lineno}: not JSON ({exc.msg})") from None
        rows = payload.get("annotations") if isinstance(payload, dict) else payload
        if not isinstance(rows, list):
            raise DataError(f"{path}: expected a list of annotations (or an object with "
                            f"\"annotations\")")
        out = []
        for n, row in enumerate(rows, start=1):
            if not isinstance(row, dict):
                raise DataError(f"{path} row {n}: not an object")
            out.append((f"{path} row {n}", row))
        return out
    reader = csv.DictReader(io.StringIO(text))
    if not reader.fieldnames or "uid" not in reader.fieldnames:
        raise DataError(f"{path}:1: not an annotation csv (the header has no uid column)")
    out = []
    for n, row in enumerate(reader, start=1):
        if None in row:
            raise DataError(f"{path} row {n} (line {reader.line_num}): more cells than the "
                            f"header has columns")
        out.append((f"{path} row {n} (line {reader.line_num})", row))
    return out


def _import(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from workbench.annotate.references import DataIndex, check_annotation
    from workbench.annotate.store import AnnotationStore, annotation_from_mapping

    rebase = getattr(args, "data", None)
    rows = read_annotations(args.file)
    annotations = []
    for where, values in rows:
        try:
            a = annotation_from_mapping(values)
        except DataError as exc:
            raise DataError(f"{where}: {exc}; nothing imported") from None
        if rebase is not None:
            a = replace(a, data_root=str(Path(rebase).expanduser().resolve()))
        annotations.append((where, a))
    roots = sorted({a.data_root for _, a in annotations})
    path = db_path(args, Path(roots[0]) if len(roots) == 1 else data_root(args))
    indexes: dict[str, DataIndex] = {}
    with AnnotationStore(path, readonly=True) as store:
        known_tags = store.tag_names()
        have = {a.uid for a in store.query()}
    for where, a in annotations:
        try:
            if a.tag not in known_tags:
                raise DataError(f"field tag: unknown tag {a.tag!r} (known: "
                                f"{', '.join(sorted(known_tags))})")
            if a.uid in have:
                continue
            if a.data_root not in indexes:
                if not (Path(a.data_root) / "training").is_dir():
                    raise DataError(f"field data_root: {a.data_root} is not a data root here "
                                    f"(import --data ROOT rebases every row)")
                indexes[a.data_root] = DataIndex(a.data_root)
            check_annotation(indexes[a.data_root], a, require_results=False)
        except DataError as exc:
            raise DataError(f"{where}: {exc}; nothing imported") from None
    fresh = [a for _, a in annotations if a.uid not in have]
    with AnnotationStore(path) as store:
        store.add(fresh)
    print(f"imported {len(fresh)} annotations into {path} ({len(annotations) - len(fresh)} "
          f"already there, same uid)")
    return 0


def _auto(args: argparse.Namespace) -> int:
    from workbench.annotate.auto import AutoTagConfig, auto_annotations
    from workbench.annotate.store import AnnotationStore

    run = _run_config(args.results)
    if getattr(args, "data", None) is None and run.get("data"):
        args.data = Path(run["data"])
    root = data_root(args)
    _index(root)
    config = AutoTagConfig(occlusion_min=args.occlusion_min, truncation_min=args.truncation_min,
                           distance_min_m=args.distance_min, dark_max=args.dark_max,
                           detection_iou=args.det_iou, fp_gt_iou_max=args.fp_iou_max)
    annotations, seqs, n_events = auto_annotations(root, args.results, config, args.cls,
                                                   args.dets, split_names(args.seqs))
    path = db_path(args, root)
    with AnnotationStore(path) as store:
        sync = store.sync_auto(str(args.results.resolve()), annotations, seqs)
        humans = sum(len(store.query(seq=s, source="human")) for s in seqs)
    print(f"auto-tagged {n_events} error events of {args.results} (sequences "
          f"{', '.join(seqs)}) with {len(annotations)} tags: {sync.added} added, "
          f"{sync.updated} updated, {sync.unchanged} unchanged, {sync.removed} removed; "
          f"{humans} human annotations of these sequences untouched; database {path}")
    return 0


def _tags(args: argparse.Namespace) -> int:
    from workbench.annotate.store import AnnotationStore

    path = db_path(args)
    if args.add is not None:
        with AnnotationStore(path) as store:
            tag = store.add_tag(args.add, args.description)
        print(f"added tag {tag.name!r} to {path}")
        return 0
    with AnnotationStore(path, readonly=True) as store:
        for tag in store.tags():
            print(f"{tag.name:<24} {'' if tag.builtin else '(added) '}{tag.description}")
    return 0


def _info(args: argparse.Namespace) -> int:
    from workbench.annotate.store import SCHEMA_VERSION, AnnotationStore

    path = db_path(args)
    if getattr(args, "data", None) is not None or getattr(args, "db", None) is None:
        print(f"data root: {data_root(args)}")
    print(f"database:  {path}{'' if path.is_file() else ' (not created yet)'}")
    with AnnotationStore(path, readonly=True) as store:
        history = [(v, t) for v, t in store.schema_history() if v <= store.file_version]
        note = f", migrations: {', '.join(f'{v} at {t}' for v, t in history)}" if history else ""
        older = " (upgraded by the next write)" if 0 < store.file_version < SCHEMA_VERSION else ""
        print(f"schema:    version {store.file_version or 'none'}{older}; this program: "
              f"{SCHEMA_VERSION}{note}")
        print(f"annotations: {store.count()}")
        for tag, source, count in store.counts_by_tag():
            print(f"  {tag:<24} {source:<6} {count}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
