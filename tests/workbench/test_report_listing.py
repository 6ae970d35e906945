"""The report at fleet scale (workbench/report/listing.py): a page that lists a bounded set of
the error rows, counts and errors.csv of every row, the same sections as an unbounded page."""

from __future__ import annotations

import csv
import json
import re

import numpy as np
import pytest

from tracker.metrics import EvalConfig
from tracker.sequence import Sequence
from workbench.analysis.errors import ErrorTable, box_instances
from workbench.analysis.events import ERROR_CODES
from workbench.analysis.pipeline import analyse_sequence
from workbench.analysis.run import prepare_run
from workbench.report import listing
from workbench.report.cli import main
from workbench.report.listing import ErrorCounts, ErrorListing, kept_rows


@pytest.fixture(scope="module")
def world_table(world_root) -> ErrorTable:
    dets = world_root / "detections" / "sim" / "Car"
    tables = []
    for name in ("0000", "0001"):
        run = prepare_run(Sequence(world_root, name, detections=dets), "Car")
        tables.append(analyse_sequence(run, EvalConfig(cls="Car", mode="2d"), run.model).errors)
    return ErrorTable.concatenate(tables)


def test_the_listing_pruned_as_it_goes_keeps_what_the_whole_table_would(world_table,
                                                                        monkeypatch):
    """Rows added 5 at a time, pruned whenever they pass twice the bound: the same rows, with
    their row numbers, as the selection over the whole table; counts of every row."""
    monkeypatch.setattr(listing, "LISTED_PER_CODE", 1)
    monkeypatch.setattr(listing, "TOP_DECISIONS", 2)
    table = world_table
    assert len(table) > 2 * ErrorListing().bound          # it prunes on the way
    kept = ErrorListing()
    for start in range(0, len(table), 5):
        kept.add(table[start:start + 5])
    listed, rows, boxes = kept.table()
    expected = np.flatnonzero(kept_rows(table)) + 1
    assert rows.tolist() == expected.tolist() and len(rows) < len(table)
    assert listed.event_id.tolist() == table.event_id[expected - 1].tolist()
    # Each kept row's error box is its index among all its frame's boxes, not the kept ones.
    r = table.records
    assert boxes.tolist() == box_instances(r.sequence, r.frame, table.error,
                                           r.gt_id)[expected - 1].tolist()
    assert (boxes != box_instances(listed.records.sequence, listed.records.frame,
                                   listed.error, listed.records.gt_id)).any()
    whole = ErrorCounts()
    whole.add(table)
    assert kept.counts == whole and whole.rows == len(table)
    assert whole.codes == {c: int((table.error == c).sum()) for c in ERROR_CODES}
    # What is kept: the first row of each code, of each blame x code, the smallest margins.
    for code in ERROR_CODES:
        of_code = np.flatnonzero(table.error == code)
        assert of_code[:1].tolist() == [r - 1 for r in rows if table.error[r - 1] == code][:1]
    finite = np.flatnonzero(np.isfinite(table.margin))
    smallest = finite[np.argsort(table.margin[finite], kind="stable")[:2]]
    assert set((smallest + 1).tolist()) <= set(rows.tolist())


def _sections(page: str) -> dict[str, str]:
    return dict(re.findall(r'<section id="([^"]+)">(.*?)</section>', page, re.S))


def _rows(page: str) -> list[tuple[int, str]]:
    return [(int(n), eid) for n, eid in
            re.findall(r'<tr class="err" id="row-(\d+)" data-event-id="([^"]+)"', page)]


def test_a_capped_page_lists_fewer_rows_and_says_the_rest(world_root, tmp_path, monkeypatch,
                                                          capsys):
    """The same report with the listing capped at 2 rows per error code: metrics.json,
    errors.csv, the summary, blame and margin sections are the same; the page lists the
    capped rows under their errors.csv row numbers and says how many there are in all."""
    args = ["--data", str(world_root), "--dets", str(world_root / "detections" / "sim" / "Car"),
            "--gallery", "1", "--no-images"]
    assert main([*args, "--out", str(tmp_path / "whole")]) == 0
    monkeypatch.setattr(listing, "LISTED_PER_CODE", 2)
    assert main([*args, "--out", str(tmp_path / "capped")]) == 0
    out = capsys.readouterr().out
    # The comparison reads every row back, not the listed ones: against itself, no change.
    assert main([*args, "--out", str(tmp_path / "compared"), "--compare",
                 str(tmp_path / "whole")]) == 0
    compare = json.loads((tmp_path / "compared" / "metrics.json").read_text())["compare"]
    assert compare["changed"] is False and compare["introduced"] == 0
    whole, capped = tmp_path / "whole", tmp_path / "capped"
    assert (whole / "errors.csv").read_bytes() == (capped / "errors.csv").read_bytes()
    metrics = [json.loads((d / "metrics.json").read_text()) for d in (whole, capped)]
    for m in metrics:
        m.pop("timings_s")
    assert metrics[0] == metrics[1]
    with (whole / "errors.csv").open(newline="") as f:
        table = list(csv.DictReader(f))
    csv_ids = [r["event_id"] for r in table]
    assert f"{len(csv_ids)} error events in" in out.splitlines()[-2]
    pages = [(d / "index.html").read_text() for d in (whole, capped)]
    rows = [_rows(p) for p in pages]
    assert rows[0] == [(i + 1, eid) for i, eid in enumerate(csv_ids)]
    assert len(rows[1]) < len(rows[0])
    assert all(csv_ids[n - 1] == eid for n, eid in rows[1])
    # Listed, from errors.csv's columns: the first 2 of each code, the first of each blame x
    # code, the smallest margins.
    expected, seen = set(), {}
    for n, r in enumerate(table, start=1):
        for key, limit in ((r["error"], 2), ((r["blame"], r["error"]), 1)):
            if seen.get(key, 0) < limit and key[0] != "":
                seen[key] = seen.get(key, 0) + 1
                expected.add(n)
    margins = sorted((float(r["margin"]), n) for n, r in enumerate(table, start=1)
                     if r["margin"])
    expected |= {n for _, n in margins[:listing.TOP_DECISIONS]}
    assert {n for n, _ in rows[1]} == expected
    sections = [_sections(p) for p in pages]
    for name in ("blame", "margins", "clear", "hota", "histograms"):
        assert sections[0][name] == sections[1][name], name
    summary = [s["summary"] for s in sections]
    assert summary[0] == summary[1]
    assert f"{len(csv_ids)} error events in <a href=\"errors.csv\">errors.csv</a>; listed " \
           f"here: {len(rows[1])}, the first 2 of each error kind" in sections[1]["errors"]


def test_errors_csv_from_the_map_steps_rows_is_the_csv_of_the_merged_rows(world_root,
                                                                          tmp_path):
    """The reduce step concatenates the partials' NAME.csv rows; without them it formats the
    rows again from the partials' tables: the same bytes either way."""
    args = ["--data", str(world_root), "--dets", str(world_root / "detections" / "sim" / "Car")]
    parts = tmp_path / "partials"
    assert main([*args, "--write-partials", str(parts), "--no-images"]) == 0
    assert sorted(p.name for p in parts.glob("*.csv")) == ["0000.csv", "0001.csv"]
    assert main([*args, "--partials", str(parts), "--out", str(tmp_path / "a"),
                 "--no-images", "--gallery", "0"]) == 0
    for p in parts.glob("*.csv"):
        p.unlink()
    assert main([*args, "--partials", str(parts), "--out", str(tmp_path / "b"),
                 "--no-images", "--gallery", "0"]) == 0
    a, b = ((tmp_path / d / "errors.csv").read_bytes() for d in ("a", "b"))
    assert a == b and a.count(b"\n") > 10


@pytest.mark.slow
def test_a_capped_page_counts_the_tags_of_every_event(world_root, tmp_path, monkeypatch):
    """Every error event tagged automatically: the page that lists 1 row per code counts the
    tags of all of them, as the whole page does (their event ids read back from the
    partials)."""
    from tracker.cli import track
    from workbench.annotate.cli import main as annotate

    dets = world_root / "detections" / "sim" / "Car"
    results, db = tmp_path / "results", tmp_path / "tags.sqlite"
    assert track.main(["--data", str(world_root), "--dets", str(dets), "--out",
                       str(results)]) == 0
    assert annotate(["auto", "--db", str(db), "--data", str(world_root), "--results",
                     str(results)]) == 0
    args = ["--data", str(world_root), "--results", str(results), "--db", str(db),
            "--gallery", "0", "--no-images", "--no-blame"]
    assert main([*args, "--out", str(tmp_path / "whole")]) == 0
    monkeypatch.setattr(listing, "LISTED_PER_CODE", 1)
    assert main([*args, "--out", str(tmp_path / "capped")]) == 0
    tags = [json.loads((tmp_path / d / "metrics.json").read_text())["annotations"]
            for d in ("whole", "capped")]
    assert tags[0] == tags[1] and tags[0]["split"]["events"] > 10
    assert tags[0]["split"]["untagged"] < tags[0]["split"]["events"]
    pages = [_sections((tmp_path / d / "index.html").read_text()) for d in ("whole", "capped")]
    assert pages[0]["tags"] == pages[1]["tags"]
    assert len(_rows((tmp_path / "capped" / "index.html").read_text())) < \
        tags[0]["split"]["events"]
