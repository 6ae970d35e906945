"""The subcommands of ``python -m workbench.annotate`` (:mod:`.cli` parses the options and
calls one of these with them).

Each takes the parsed ``argparse.Namespace`` and returns the exit code, raising
:class:`~tracker.errors.DataError` for bad input (the command wrapper prints it as one line,
exit 2). Every line printed goes through :func:`echo`: text from the database is escaped for
the terminal (:mod:`.terminal`).
"""

from __future__ import annotations

import argparse
import io
import json
import os
import re
import sys
from pathlib import Path

from tracker.cli.common import split_names
from tracker.errors import DataError
from workbench.annotate.terminal import printable


# ------------------------------------------------------------------------------ helpers
def echo(line: str, file=None) -> None:
    """Print one line of the command's output, terminal-safe (:mod:`.terminal`)."""
    print(printable(line), file=file if file is not None else sys.stdout)


def printable_lines(text: str) -> str:
    return "".join(printable(line) + "\n" for line in text.splitlines())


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


#: In ``correct``, ``track_id`` is the label field a correction sets, not ``--track``.
_CORRECT_OPTIONS = {k: v for k, v in _OPTIONS.items() if k != "track_id"}


def _refuse(exc: DataError, options: dict = _OPTIONS) -> DataError:
    if str(exc).startswith("annotation refused"):
        return exc
    text = re.sub(r"^field (\w+):", lambda m: f"field {m[1]} ({options[m[1]]}):"
                  if m[1] in options else m[0], str(exc))
    return DataError(f"annotation refused, nothing written: {text}")


def _store_and_add(path: Path, annotations: list, index, options: dict = _OPTIONS) -> list:
    """Check tags and references (read-only), then write everything in one transaction."""
    from workbench.annotate.references import check_annotation
    from workbench.annotate.store import AnnotationStore

    with AnnotationStore(path, readonly=True) as store:
        for a in annotations:
            try:
                store.check_tag(a.tag)
            except DataError as exc:
                raise _refuse(exc, options) from None
    for a in annotations:
        try:
            check_annotation(index, a)
        except DataError as exc:
            raise _refuse(exc, options) from None
    with AnnotationStore(path) as store:
        return store.add(annotations)


def _describe(a) -> str:
    """``0000 frame 12 track 5 #occlusion (human, alice)``."""
    frames = f"frame {a.frame}" if a.frame_stop is None else f"frames {a.frame}:{a.frame_stop}"
    target = "" if a.target == "frames" else " " + a.describe_target().split(" @ ")[0]
    return f"{a.seq} {frames}{target} #{a.tag} ({a.source}, {a.author})"


# ------------------------------------------------------------------------------ commands
def add(args: argparse.Namespace) -> int:
    root = data_root(args)
    index = _index(root)
    try:
        annotation = _annotation_to_add(args, root)
    except DataError as exc:
        raise _refuse(exc) from None
    path = db_path(args, root)
    (stored,) = _store_and_add(path, [annotation], index)
    echo(f"added {stored.id}: {_describe(stored)} to {path}")
    return 0


def _annotation_to_add(args: argparse.Namespace, root: Path):
    from workbench.annotate.records import Annotation
    from workbench.annotate.references import parse_event_id, parse_link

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


def correct(args: argparse.Namespace) -> int:
    from workbench.annotate.corrections import complete_added_fields, parse_fields
    from workbench.annotate.records import Annotation, canonical_correction

    root = data_root(args)
    index = _index(root)
    try:
        frame, frame_stop = _frames(args)
        if args.seq is None or frame is None:
            raise DataError("--seq and --frame F (or --frames A:B) are required")
        index.check_sequence(args.seq)
        if args.add is not None:
            fields = _option(parse_fields, "--add", args.add)
            fields = _option(complete_added_fields, "--add", fields,
                             root / "training" / "calib" / f"{args.seq}.txt")
            gt_id = int(fields["track_id"])
            if args.gt is not None and args.gt != gt_id:
                raise DataError(f"--gt {args.gt} differs from the added box's track_id {gt_id}")
            correction = {"op": "add", "fields": fields}
        else:
            if args.gt is None:
                raise DataError("--gt ID is required with --set / --delete")
            gt_id = args.gt
            correction = ({"op": "delete"} if args.delete
                          else {"op": "modify", "fields": _option(parse_fields, "--set",
                                                                  args.set)})
    except DataError as exc:
        raise _refuse(exc, _CORRECT_OPTIONS) from None
    annotation = Annotation(data_root=str(root), seq=args.seq, frame=frame,
                            frame_stop=frame_stop, target="gt", gt_id=gt_id, tag=args.tag,
                            note=args.note, source="human",
                            correction=canonical_correction(correction))
    path = db_path(args, root)
    (stored,) = _store_and_add(path, [annotation], index, _CORRECT_OPTIONS)
    echo(f"added {stored.id}: {_describe(stored)} correction {correction['op']} to {path}")
    return 0


def _option(function, option: str, *args):
    """``function(*args)``, its DataError prefixed with the option its input came from."""
    try:
        return function(*args)
    except DataError as exc:
        raise DataError(f"{option}: {exc}") from None


def _filters_of(args: argparse.Namespace) -> dict:
    # An explicit --data filters to that data root; a default one only picks the database.
    explicit_root = str(data_root(args)) if getattr(args, "data", None) is not None else None
    return {"seq": args.seq, "tag": args.tag, "source": args.source, "frame": args.frame,
            "target": args.target, "corrections_only": args.corrections,
            "data_root": explicit_root}


_LIST_COLUMNS = ("id", "seq", "tag", "source", "author", "created_utc", "note", "correction")


def list_(args: argparse.Namespace) -> int:
    from workbench.annotate.records import TARGET_COLUMNS, describe_target
    from workbench.annotate.store import AnnotationStore
    from workbench.annotate.terminal import json_printable

    path = db_path(args)
    out = sys.stdout
    with AnnotationStore(path, readonly=True) as store:
        if args.json:           # one object per line, encoded by SQLite (C0 controls escaped)
            rows = store.query_json(**_filters_of(args))
            out.write(json_printable("[\n" + ",\n".join(rows) + "\n]\n") if rows else "[]\n")
            return 0
        rows = store.query_columns(_LIST_COLUMNS + TARGET_COLUMNS, **_filters_of(args))
    if not rows:
        exists = "" if path.is_file() else " (the database does not exist yet)"
        echo(f"no annotations in {path}{exists}", sys.stderr)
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
        # One escape per row: a newline in a note becomes \n, the row stays one line.
        lines.append(printable(f"{id_:>6}  {seq:<4}  {frames:<9}  {target:<26}  {tag:<23}  "
                               f"{source:<6}  {author[:10]:<10}  {created[:10]:<10}  {note}"))
    out.write("\n".join(lines) + "\n")
    echo(f"{len(rows)} annotations in {path}", sys.stderr)
    return 0


def remove(args: argparse.Namespace) -> int:
    from workbench.annotate.store import AnnotationStore

    path = db_path(args)
    if not path.is_file():
        raise DataError(f"{path}: no annotation database here (nothing to remove)")
    with AnnotationStore(path) as store:
        removed = store.remove(args.ids)
    for a in removed:
        echo(f"removed {a.id}: {_describe(a)}")
    return 0


def export(args: argparse.Namespace) -> int:
    """csv / json to ``--out`` (the writer rule of :mod:`tracker.outputs`, checked before the
    query; written whole, through a temporary file) or stdout; label_02 to a folder."""
    from tracker.outputs import check_output_file, check_output_folder, write_file_atomically
    from workbench.annotate.exchange import is_export, write_csv, write_json
    from workbench.annotate.store import AnnotationStore

    path = db_path(args)
    if args.out is not None:
        out = Path(os.path.abspath(args.out.expanduser()))
        database = Path(os.path.abspath(path))
        if out in (database, *(database.with_name(database.name + s) for s in ("-wal", "-shm",
                                                                                 "-journal"))):
            raise DataError(f"--out {out}: is the annotation database (--db); choose another "
                            f"file name")
        if args.format == "label_02":
            from workbench.annotate.corrections import WRITER

            check_output_folder(out, args.overwrite, WRITER)
        else:
            check_output_file(out, "--out", overwrite=args.overwrite, is_own=is_export,
                              what="an annotation export of this command")
    with AnnotationStore(path, readonly=True) as store:
        rows = store.query(**_filters_of(args))
    if args.format == "label_02":
        from workbench.annotate.corrections import export_label_02

        if args.out is None:
            raise DataError("--format label_02 needs --out DIR (a corrected data root)")
        summary = export_label_02(data_root(args), [a for a in rows if a.correction],
                                  args.out, database=path, overwrite=args.overwrite)
        for warning in summary.warnings:
            echo(f"warning: {warning}", sys.stderr)
        echo(f"wrote corrected labels to {summary.out} ({summary.applied} corrections in "
             f"sequences {', '.join(summary.corrected_sequences) or 'none'}); evaluate with: "
             f"python -m tracker.evaluate --data {summary.out} --results DIR")
        return 0
    writer = write_csv if args.format == "csv" else write_json
    text = io.StringIO()
    writer(rows, text)
    if args.out is None:
        # On a terminal, csv cells are escaped like every other output (json already is).
        sys.stdout.write(printable_lines(text.getvalue()) if sys.stdout.isatty()
                         else text.getvalue())
        return 0
    write_file_atomically(out, text.getvalue())
    echo(f"wrote {len(rows)} annotations to {out}")
    return 0


def import_(args: argparse.Namespace) -> int:
    from workbench.annotate.exchange import import_annotations, parse_rows

    rebase = getattr(args, "data", None)
    annotations = parse_rows(args.file, rebase)
    roots = sorted({a.data_root for _, a in annotations})
    path = db_path(args, Path(roots[0]) if len(roots) == 1 else data_root(args))
    result = import_annotations(annotations, path)
    skipped = ""
    if result.present:
        skipped = f"; skipped {result.present} already there (same uid)"
        if result.differing:
            skipped += (f", {result.differing} of them with other content than the stored "
                        f"copy, which is kept (uid {', '.join(result.examples)}"
                        f"{' ...' if result.differing > len(result.examples) else ''})")
    echo(f"imported {result.imported} annotations from {args.file} into {path}{skipped}")
    return 0


def auto(args: argparse.Namespace) -> int:
    from tracker.errors import ConfigError
    from workbench.annotate.auto import THRESHOLD_OPTIONS, AutoTagConfig, auto_annotations
    from workbench.annotate.store import AnnotationStore

    try:
        config = AutoTagConfig(**{name: getattr(args, name) for name in THRESHOLD_OPTIONS})
    except ConfigError as exc:          # before any work: name the option, not the field
        name = next((n for n in THRESHOLD_OPTIONS if str(exc).startswith(f"field {n}")), None)
        if name is None:
            raise
        raise DataError(f"{THRESHOLD_OPTIONS[name][0]} {getattr(args, name)!r}: "
                        f"{str(exc).split(': ', 1)[-1].split(', got')[0]}") from None
    run = _run_config(args.results)
    if getattr(args, "data", None) is None and run.get("data"):
        args.data = Path(run["data"])
    root = data_root(args)
    _index(root)
    annotations, seqs, n_events = auto_annotations(root, args.results, config, args.cls,
                                                   args.dets, split_names(args.seqs))
    path = db_path(args, root)
    with AnnotationStore(path) as store:
        sync = store.sync_auto(str(args.results.resolve()), annotations, seqs)
        humans = sum(len(store.query(seq=s, source="human")) for s in seqs)
    echo(f"auto-tagged {n_events} error events of {args.results} (sequences "
         f"{', '.join(seqs)}) with {len(annotations)} tags: {sync.added} added, "
         f"{sync.updated} updated, {sync.unchanged} unchanged, {sync.removed} removed; "
         f"{humans} human annotations of these sequences untouched; database {path}")
    return 0


def tags(args: argparse.Namespace) -> int:
    from workbench.annotate.store import AnnotationStore

    path = db_path(args)
    if args.add is not None:
        with AnnotationStore(path) as store:
            tag = store.add_tag(args.add, args.description)
        echo(f"added tag {tag.name!r} to {path}")
        return 0
    with AnnotationStore(path, readonly=True) as store:
        for tag in store.tags():
            echo(f"{tag.name:<24} {'' if tag.builtin else '(added) '}{tag.description}")
    return 0


def info(args: argparse.Namespace) -> int:
    from workbench.annotate.schema import SCHEMA_VERSION
    from workbench.annotate.store import AnnotationStore

    path = db_path(args)
    if getattr(args, "data", None) is not None or getattr(args, "db", None) is None:
        echo(f"data root: {data_root(args)}")
    echo(f"database:  {path}{'' if path.is_file() else ' (not created yet)'}")
    with AnnotationStore(path, readonly=True) as store:
        created = [t for v, t in store.schema_history() if v == store.file_version]
        since = f", since {created[0]}" if store.file_version and created else ""
        echo(f"schema:    version {store.file_version or 'none'}{since}; this program: "
             f"{SCHEMA_VERSION}")
        echo(f"annotations: {store.count()}")
        for tag, source, count in store.counts_by_tag():
            echo(f"  {tag:<24} {source:<6} {count}")
    return 0
