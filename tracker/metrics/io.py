"""Evaluating result folders: KITTI label and result files in, an :class:`Evaluation` out."""

from __future__ import annotations

from pathlib import Path

from tracker.boxes import BoxesCam
from tracker.errors import DataError
from tracker.kitti import load_tracking_file
from tracker.metrics.clear import DEFAULT_CONFIG, EvalConfig, Evaluation, evaluate
from tracker.sequence import Sequence


def evaluate_dirs(data_root: str | Path, results_dir: str | Path, seqs: list[str] | None = None,
                  config: EvalConfig = DEFAULT_CONFIG) -> Evaluation:
    """Evaluate the result files ``results_dir/00NN.txt`` against ``data_root/training``
    (the files as :func:`load_result_dirs` reads them)."""
    return evaluate(*load_result_dirs(data_root, results_dir, seqs), config)


def load_result_dirs(data_root: str | Path, results_dir: str | Path, seqs: list[str] | None = None
                     ) -> tuple[dict[str, BoxesCam], dict[str, BoxesCam], dict[str, int]]:
    """(labels, results, frame counts) per sequence, the inputs of :func:`evaluate`.

    ``seqs`` None means every sequence with a label file. N comes from
    ``Sequence(data_root, name).frame_count`` (a seqmap, the oxts, the devkit's frame table for
    KITTI train sequences ...; never the labels' largest frame); the labels are
    ``Sequence(...).gt``, so record ``gt_index`` values index it. A missing label or result file
    raises :class:`DataError` naming it, and so does a label or result row outside frames
    0..N-1 (file and line: the devkit would silently skip result frames beyond N); an empty
    result file means no tracks.
    """
    root, results_dir = Path(data_root), Path(results_dir)
    label_dir = root / "training" / "label_02"
    if not results_dir.is_dir():
        raise DataError(f"{results_dir}: result folder not found")
    if seqs is None:
        seqs = sorted(p.stem for p in label_dir.glob("*.txt"))
        if not seqs:
            raise DataError(f"{label_dir}: no label files")
    gt, results, num_frames = {}, {}, {}
    for name in seqs:
        label_path = label_dir / f"{name}.txt"
        if not label_path.is_file():
            from tracker.sequence import labelled_sequences, shown_names

            raise DataError(f"{label_path}: label file not found (sequence {name}; labelled "
                            f"sequences: {shown_names(labelled_sequences(root)) or 'none'})")
        sequence = Sequence(root, name)
        result_path = results_dir / f"{name}.txt"
        if not result_path.is_file():
            from tracker.sequence import shown_names

            found = shown_names(p.stem for p in results_dir.glob("*.txt")) or "none"
            raise DataError(f"{result_path}: result file not found (sequence {name}; result "
                            f"files there: {found}; --seqs names the sequences to evaluate)")
        n, source = sequence.frame_count
        gt[name] = sequence.gt
        num_frames[name] = n
        results[name] = load_tracking_file(result_path, max_frame=n - 1, frames_source=source)
    return gt, results, num_frames


def unlisted_result_files(results_dir: str | Path) -> list[Path] | None:
    """Result files of a folder that its manifest (``config.json``, written by
    ``tracker.track``) does not list: left over from another run. None without a manifest."""
    from tracker.outputs import read_manifest

    results_dir = Path(results_dir)
    manifest = read_manifest(results_dir)
    if manifest is None or not isinstance(manifest.get("result_files"), list):
        return None
    listed = set(manifest["result_files"])
    return sorted(p for p in results_dir.glob("*.txt") if p.name not in listed)


def results_settings(results: str | Path | None, cls: str | None, seqs: list[str] | None,
                     default_cls: str = "Car") -> tuple[str, list[str] | None]:
    """The class and the sequences to evaluate (or replay, report ...) a results folder with:
    the run's manifest decides.

    ``results``: a result folder, or one result file (its folder's manifest counts), or None
    (no saved results: the options alone decide). ``cls`` / ``seqs``: the ``--cls`` and
    ``--seqs`` options (None when not given). Returns (the KITTI class name, the sequence
    names or None for "every labelled sequence").

    The manifest (``config.json``, written by ``tracker.track`` and ``workbench.batch``) names
    the class the run tracked and the sequences it wrote. Without the options, those are used;
    a ``--cls`` that contradicts the manifest is a DataError naming both (scoring a Pedestrian
    run as Car gives MOTA 0 % with every object missed, which is never what was meant); a
    ``--seqs`` naming a sequence the run did not write is one too. Without a manifest the
    options (or ``default_cls``) decide.
    """
    from tracker.classes import kitti_class
    from tracker.outputs import load_manifest

    given = None
    if cls is not None:
        given = kitti_class(cls)
        if given is None:
            raise DataError(f"--cls {cls!r}: not a KITTI class")
    manifest: dict = {}
    folder = None
    if results is not None:
        folder = Path(results) if Path(results).is_dir() else Path(results).parent
        manifest = load_manifest(folder)
    tracked = manifest.get("tracker", {}).get("cls") if isinstance(manifest.get("tracker"),
                                                                   dict) else None
    run_cls = kitti_class(tracked) if isinstance(tracked, str) else None
    if given is not None and run_cls is not None and given != run_cls:
        raise DataError(f"--cls {given} contradicts {folder / 'config.json'}: the run tracked "
                        f"{run_cls}; leave --cls out (the manifest decides) or pass "
                        f"--cls {run_cls}")
    written = manifest.get("sequences")
    run_seqs = [str(s) for s in written] if isinstance(written, list) else None
    if seqs is not None and run_seqs is not None:
        missing = [s for s in seqs if s not in run_seqs]
        if missing:
            raise DataError(f"--seqs: {', '.join(missing)} not in the run "
                            f"({folder / 'config.json'} lists {', '.join(run_seqs)})")
    return (given or run_cls or kitti_class(default_cls) or default_cls,
            seqs if seqs is not None else run_seqs)
