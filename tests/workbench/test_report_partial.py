"""The report as a map-reduce (workbench/report/partial.py): the merged partials give the numbers
and files of the whole analyses taken at once, to the bit.

The oracle is the serial computation over every sequence's analysis held in memory together
(what the report did before the partials): the whole-set evaluation, HOTA, identity and
histograms, ``ErrorTable.concatenate`` written by ``write_csv``, the blame's ``oracle_mota`` and
``combination_notes``, the matching table over all sequences, the fragile decisions sorted as
one list.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tracker.metrics import EvalConfig, MotCounts, clear_mot, evaluate, finite_values
from tracker.metrics.hota import evaluate_hota
from tracker.metrics.identity import evaluate_identity
from tracker.sequence import Sequence
from workbench.analysis.blame import combination_notes, oracle_mota
from workbench.analysis.errors import ErrorTable, write_csv
from workbench.analysis.histograms import ConditionValues, condition_histograms
from workbench.analysis.pipeline import analyse_sequence
from workbench.analysis.run import prepare_run
from workbench.report.build import ReportOptions, matching_report
from workbench.report.cli import main
from workbench.report.partial import (
    FRAGILE_KEPT,
    CountsFold,
    PartialMerge,
    margin_counts,
    matching_key,
    reduce_sequence,
)
from workbench.report.partial_files import read_partial, write_partial
from workbench.report.sections import TOP_DECISIONS


def _serial_reference(root: Path, dets: Path, seqs: list[str], out: Path) -> dict:
    """metrics.json's numbers and errors.csv computed over all analyses at once."""
    from tracker.costs.learned import LearnedCostModel
    from tracker.learn.data import first_pass_velocity, load_sequences
    from tracker.learn.matching import matching_table
    from tracker.nets.inputs import DEFAULT_CROP_PX

    config = EvalConfig(cls="Car", mode="2d")
    analyses = []
    for name in seqs:
        run = prepare_run(Sequence(root, name, detections=dets), "Car")
        analyses.append(analyse_sequence(run, config, run.model))
    total = clear_mot(MotCounts.combine(next(iter(a.evaluation.counts.values()))
                                        for a in analyses))
    gt = {a.run.sequence.name: a.run.sequence.gt for a in analyses}
    tracks = {a.run.sequence.name: a.run.tracks for a in analyses}
    frames = {a.run.sequence.name: a.run.sequence.num_frames for a in analyses}
    hota, identity = {}, None
    for mode in ("2d", "3d"):
        evaluation = evaluate(gt, tracks, frames, EvalConfig(cls="Car", mode=mode))
        hota[mode] = evaluate_hota(evaluation, gt, tracks)
        if mode == "2d":
            identity = evaluate_identity(evaluation, gt, tracks)
    errors = ErrorTable.concatenate([a.errors for a in analyses])
    offsets = np.cumsum([0] + [len(a.run.detections) for a in analyses])
    histograms = condition_histograms(
        ConditionValues.concatenate([a.detections for a in analyses]),
        np.concatenate([a.link_dst + o for a, o in zip(analyses, offsets, strict=False)]),
        np.concatenate([a.link_wrong for a in analyses]), errors.conditions,
        errors.records.kind, errors.error)
    blames = [a.blame for a in analyses]
    write_csv(out / "errors.csv", errors)
    fragile = []
    for a in analyses:
        d = a.decisions
        for j in np.flatnonzero(d.correct & np.isfinite(d.margin)):
            fragile.append((float(d.margin[j]), d.sequence, int(d.src[j]), int(d.dst[j])))
    fragile.sort(key=lambda x: x[0])
    margin = np.concatenate([a.decisions.margin for a in analyses])
    correct = np.concatenate([a.decisions.correct for a in analyses])
    models = {a.run.sequence.name: a.run.model for a in analyses}
    learned = all(isinstance(m, LearnedCostModel) for m in models.values())
    sequences = load_sequences(root, dets, seqs, "Car", DEFAULT_CROP_PX)

    def net_scores(seq, pairs):
        if len(pairs) == 0:
            return np.zeros(0)
        return models[seq.name].link_theta(pairs.detections, pairs.links).astype(np.float64)

    configs = {a.run.sequence.name: a.run.config for a in analyses}
    table, counts = matching_table(
        sequences, analyses[0].run.config.graph, net_scores if learned else None,
        lambda seq: first_pass_velocity(seq, models[seq.name], configs[seq.name]))
    return {
        "total": finite_values(total.as_dict()),
        "per_sequence": {a.run.sequence.name: finite_values(a.evaluation.total.as_dict())
                         for a in analyses},
        "hota": {m: {"total": finite_values(h.total.as_dict()),
                     "per_sequence": {k: finite_values(v.as_dict())
                                      for k, v in h.per_sequence.items()}}
                 for m, h in hota.items()},
        "identity": {"total": identity.total.as_dict(),
                     "per_sequence": {k: v.as_dict() for k, v in identity.per_sequence.items()}},
        "histograms": [h.as_dict() for h in histograms],
        "oracle_mota": oracle_mota(blames),
        "oracle_notes": combination_notes(blames),
        "matching": {m: r.errors for m, r in table.items()}, "matching_counts": counts,
        "fragile": fragile[:TOP_DECISIONS], "decisions": len(margin),
        "margin_counts": (margin_counts(margin[correct]), margin_counts(margin[~correct])),
    }


def _check_against_reference(root: Path, dets: Path, seqs: list[str], tmp_path: Path) -> None:
    out = tmp_path / "report"
    assert main(["--data", str(root), "--dets", str(dets), "--seqs", ",".join(seqs),
                 "--out", str(out), "--gallery", "2"]) == 0
    ref_dir = tmp_path / "reference"
    ref_dir.mkdir()
    ref = _serial_reference(root, dets, seqs, ref_dir)
    metrics = json.loads((out / "metrics.json").read_text())
    assert (out / "errors.csv").read_bytes() == (ref_dir / "errors.csv").read_bytes()
    for key in ("total", "per_sequence", "hota", "histograms", "oracle_notes"):
        assert metrics[key] == json.loads(json.dumps(ref[key])), key
    assert metrics["identity"]["total"] == ref["identity"]["total"]
    assert metrics["identity"]["per_sequence"] == ref["identity"]["per_sequence"]
    assert metrics["oracle_mota"] == pytest.approx(ref["oracle_mota"], abs=0, rel=0)
    assert {m: v["errors"] for m, v in metrics["matching"]["methods"].items()} == \
        ref["matching"]
    assert metrics["matching"]["counts"] == ref["matching_counts"]
    assert metrics["matching"]["labelled_sequences"] == len(seqs)
    # The page's numbers: the decisions' count and the fragile decisions as one sorted list.
    page = (out / "index.html").read_text()
    assert f"<p>{ref['decisions']} detection and link decisions;" in page
    for margin, sequence, src, _ in ref["fragile"]:
        assert f'<tr><td class="l">{sequence}</td>' in page and f"<td>{margin:.3f}</td>" in page
        assert f"det {src} (gt" in page
    partials = tmp_path / "partials"
    assert main(["--data", str(root), "--dets", str(dets), "--seqs", ",".join(seqs),
                 "--write-partials", str(partials)]) == 0
    for name in seqs:
        d = read_partial(partials, name).decisions
        assert len(d.fragile) <= FRAGILE_KEPT
    merged = tmp_path / "merged"
    assert main(["--data", str(root), "--dets", str(dets), "--seqs", ",".join(seqs),
                 "--out", str(merged), "--gallery", "2", "--partials", str(partials)]) == 0
    # The reduce step alone writes the same report as the map and reduce in one process.
    assert (merged / "errors.csv").read_bytes() == (out / "errors.csv").read_bytes()
    a, b = (json.loads((f / "metrics.json").read_text()) for f in (out, merged))
    a.pop("timings_s"), b.pop("timings_s")
    assert a == b
    for path in sorted(out.rglob("*.png")):
        assert path.read_bytes() == (merged / path.relative_to(out)).read_bytes(), path
    assert sorted(p.name for p in out.rglob("*.png")) == \
        sorted(p.name for p in merged.rglob("*.png"))


def test_report_from_partials_has_the_numbers_of_all_analyses_at_once(world_root, tmp_path):
    _check_against_reference(world_root, world_root / "detections" / "sim" / "Car",
                             ["0000", "0001"], tmp_path)


@pytest.mark.slow
def test_report_from_partials_on_kitti_train_sequences(kitti_root, tmp_path):
    _check_against_reference(kitti_root, kitti_root / "detections" / "pointrcnn" / "Car",
                             ["0000", "0003", "0005"], tmp_path)


def test_counts_fold_continues_the_float_sums_of_combine():
    """Many sequences of terms whose sum depends on the order of additions: the fold of one
    sequence at a time gives clear_mot's fields of MotCounts.combine to the bit."""
    rng = np.random.default_rng(7)
    parts = []
    for _ in range(40):
        n, frames = int(rng.integers(0, 50)), int(rng.integers(1, 30))
        parts.append(MotCounts(
            tp=n, tp_ignored=0, fp=int(rng.integers(0, 9)), fp_ignored=0,
            fn=int(rng.integers(0, 9)), fn_ignored=0, ids=int(rng.integers(0, 3)), frag=0,
            n_gt=n + 5, n_frames=frames, n_mt=1, n_pt=1, n_ml=0, n_trajectories=2,
            n_trajectories_ignored=0, motp_terms=rng.random(n) * 10.0 ** rng.integers(-8, 3),
            modp_terms=rng.random(frames)))
    fold = CountsFold()
    for p in parts:
        fold.add(p)
    assert clear_mot(fold.counts()) == clear_mot(MotCounts.combine(parts))
    # Adding the sequences' own sums instead would not be exact (the reason for the fold).
    sums = [float(np.cumsum(p.motp_terms)[-1]) for p in parts if len(p.motp_terms)]
    assert float(np.cumsum(sums)[-1]) != float(np.cumsum(np.concatenate(
        [p.motp_terms for p in parts]))[-1])


def test_partial_files_round_trip(world_root, tmp_path):
    dets = world_root / "detections" / "sim" / "Car"
    run = prepare_run(Sequence(world_root, "0000", detections=dets), "Car")
    config = EvalConfig(cls="Car", mode="2d")
    partial = reduce_sequence(analyse_sequence(run, config, run.model), config, None)
    write_partial(tmp_path, partial)
    back = read_partial(tmp_path, "0000")
    assert clear_mot(back.counts) == clear_mot(partial.counts)
    assert np.array_equal(back.counts.motp_terms, partial.counts.motp_terms)
    for mode in ("2d", "3d"):
        assert np.array_equal(back.hota[mode].ass_sum, partial.hota[mode].ass_sum)
    assert back.identity == partial.identity
    assert [h.as_dict() for h in back.histograms] == [h.as_dict() for h in partial.histograms]
    assert back.oracles.keys() == partial.oracles.keys()
    assert back.sources == partial.sources and back.model == partial.model
    e, f = back.errors, partial.errors
    assert np.array_equal(e.event_id, f.event_id) and np.array_equal(e.text, f.text)
    assert np.array_equal(e.margin, f.margin, equal_nan=True)
    assert e.removed_by.keys() == f.removed_by.keys()
    assert np.array_equal(back.tracks.xyz_cam_m, partial.tracks.xyz_cam_m)
    assert np.array_equal(back.detections.cls, partial.detections.cls)
    assert np.array_equal(back.decisions.fragile.margin, partial.decisions.fragile.margin)
    write_partial(tmp_path / "again", back)          # a partial read back writes as it was
    again = read_partial(tmp_path / "again", "0000")
    assert np.array_equal(again.errors.text, partial.errors.text)


def test_the_matching_table_of_many_sequences_is_a_sample_that_ignores_their_order(
        world_root, tmp_path, capsys):
    """Six labelled sequences (the world's two partials under new names), a sample of three:
    the three whose names hash lowest, whatever the order they are merged in, and the table is
    theirs alone; the note says how many it covers."""
    dets = world_root / "detections" / "sim" / "Car"
    folder = tmp_path / "partials"
    assert main(["--data", str(world_root), "--dets", str(dets), "--no-blame",
                 "--write-partials", str(folder)]) == 0
    base = [read_partial(folder, n, boxes=False) for n in ("0000", "0001")]
    names = [f"{i:04d}" for i in range(6)]
    parts = {n: replace(base[i % 2], name=n) for i, n in enumerate(names)}
    config = EvalConfig(cls="Car", mode="2d")

    def merged(order: list[str], limit: int) -> PartialMerge:
        merge = PartialMerge(config, limit)
        for n in order:
            merge.add(parts[n])
        return merge

    sample = sorted(names, key=matching_key)[:3]
    assert sample != names[:3] and sample != names[-3:]      # not the first or last merged
    forward, backward = merged(names, 3), merged(names[::-1], 3)
    assert list(forward.matching) == [n for n in names if n in sample]
    assert sorted(backward.matching) == sorted(sample)
    options = ReportOptions(root=world_root, seqs=tuple(names), dets=dets, cls="Car",
                            matching_sequences=3)
    report = matching_report(options, forward)
    assert report.counts["sequences"] == 3 and report.labelled_sequences == 6
    assert any("covers 3 of the 6 labelled sequences" in n for n in report.notes)
    alone = matching_report(replace(options, seqs=tuple(sample)),
                            merged([n for n in names if n in sample], 0))
    assert {m: r.errors for m, r in report.table.items()} == \
        {m: r.errors for m, r in alone.table.items()}
    assert not any("covers" in n for n in alone.notes)
    everything = matching_report(replace(options, matching_sequences=0), merged(names, 0))
    assert everything.counts["sequences"] == 6
    assert main(["--data", str(world_root), "--matching-sequences", "1", "--out",
                 str(tmp_path / "r")]) == 2
    assert "--matching-sequences 1" in capsys.readouterr().err


def test_a_partials_folder_holds_partials_only(world_root, tmp_path, capsys):
    folder = tmp_path / "partials"
    folder.mkdir()
    (folder / "notes.txt").write_text("mine\n")
    assert main(["--data", str(world_root), "--seqs", "0000", "--write-partials",
                 str(folder)]) == 2
    assert "not a partial" in capsys.readouterr().err
    shutil.rmtree(folder)
    assert main(["--data", str(world_root), "--seqs", "0000", "--out", str(tmp_path / "r"),
                 "--partials", str(folder)]) == 2
    assert main(["--data", str(world_root), "--seqs", "0000", "--out", str(tmp_path / "r"),
                 "--partials", str(tmp_path)]) == 2
    assert "no partial of sequence 0000" in capsys.readouterr().err


def test_errors_csv_written_in_chunks_has_the_bytes_of_one_write(world_root, tmp_path,
                                                                 monkeypatch):
    from workbench.report import data_files, partial_files

    dets = world_root / "detections" / "sim" / "Car"
    config = EvalConfig(cls="Car", mode="2d")
    tables = []
    for name in ("0000", "0001"):
        run = prepare_run(Sequence(world_root, name, detections=dets), "Car")
        tables.append(analyse_sequence(run, config, run.model).errors)
    table = ErrorTable.concatenate(tables)
    write_csv(tmp_path / "whole.csv", table)
    monkeypatch.setattr(partial_files, "CSV_CHUNK_ROWS", 7)
    assert len(table) > 7
    data_files.write_errors_csv(tmp_path / "chunked.csv", [table])
    assert (tmp_path / "chunked.csv").read_bytes() == (tmp_path / "whole.csv").read_bytes()
    # One sequence's table at a time (the fleet report's stream) gives the same bytes.
    data_files.write_errors_csv(tmp_path / "streamed.csv", tables)
    assert (tmp_path / "streamed.csv").read_bytes() == (tmp_path / "whole.csv").read_bytes()
