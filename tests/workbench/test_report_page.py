"""The report explains: every count links to exactly its rows, the error table carries the cause
and the explanation, FN split into MISS / DROP / FN, identity metrics, the matching table.

One report of the small simulated world (tests/workbench/conftest.py). The page's filter links
are checked against the rows they must show by re-implementing the filter here (a row shows when
it carries every attribute value the link names), and once in a real browser.
"""

from __future__ import annotations

import csv
import json
import re
import subprocess
import sys
from collections import Counter
from html.parser import HTMLParser
from pathlib import Path

import pytest

from workbench.report.cli import main

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def report(world_root, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("report_page")
    assert main(["--data", str(world_root), "--dets",
                 str(world_root / "detections" / "sim" / "Car"), "--out", str(out),
                 "--gallery", "1"]) == 0
    return out


class _Page(HTMLParser):
    """The filter links (their data attributes and text) and the error rows' attributes."""

    def __init__(self):
        super().__init__()
        self.links: list[tuple[dict, str]] = []
        self.rows: list[dict] = []
        self._link: dict | None = None
        self._text = ""

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "a" and "filter" in (attrs.get("class") or "") and "data-attr" in attrs:
            self._link, self._text = attrs, ""
        if tag == "tr" and attrs.get("class") == "err":
            self.rows.append(attrs)

    def handle_data(self, data):
        if self._link is not None:
            self._text += data

    def handle_endtag(self, tag):
        if tag == "a" and self._link is not None:
            self.links.append((self._link, self._text))
            self._link = None


def _page(report: Path) -> _Page:
    page = _Page()
    page.feed((report / "index.html").read_text())
    return page


def _shown(link: dict, rows: list[dict]) -> list[dict]:
    wanted = {link["data-attr"]: link["data-value"]}
    if "data-attr2" in link:
        wanted[link["data-attr2"]] = link["data-value2"]
    return [r for r in rows if all(r.get(a) == v for a, v in wanted.items())]


def _csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_every_count_link_shows_exactly_that_many_rows_of_its_bin_and_kind(report):
    """'FRAG 3' in a histogram bin shows the 3 FRAG rows of that bin, not every row of it."""
    page = _page(report)
    counted = [(link, text) for link, text in page.links if text.strip().isdigit()]
    by_code = [link for link, _ in counted if link.get("data-attr2") == "data-error"]
    assert len(by_code) > 10
    for link, text in counted:
        assert len(_shown(link, page.rows)) == int(text), (link, text)
    # The links split by error code, not by bin alone: some bin holds several codes.
    bins = Counter((link["data-attr"], link["data-value"]) for link in by_code)
    assert max(bins.values()) > 1


def test_the_error_table_carries_the_error_code_cause_and_explanation(report):
    page = (report / "index.html").read_text()
    rows = _csv(report / "errors.csv")
    assert {"error", "cause", "explanation"} <= set(rows[0])
    attrs = _page(report).rows
    assert [(r["data-event-id"], r["data-error"], r["data-cause"]) for r in attrs] == \
        [(r["event_id"], r["error"], r["cause"]) for r in rows]
    for r in rows:
        assert r["cause"] and r["explanation"].startswith(r["kind"])
        assert r["error"] in {"FP", "MISS", "DROP", "FN", "IDS", "FRAG"}
        assert (r["error"] in {"MISS", "DROP", "FN"}) == (r["kind"] == "FN")
    from html import escape

    assert all(escape(r["explanation"], quote=True) in page for r in rows[:20])


def test_missed_objects_split_into_miss_drop_and_fn_everywhere(report):
    metrics = json.loads((report / "metrics.json").read_text())
    codes, kinds = metrics["error_codes"], metrics["errors"]
    assert codes["MISS"] + codes["DROP"] + codes["FN"] == kinds["FN"] > 0
    assert codes["MISS"] > 0 and codes["DROP"] > 0
    for h in metrics["histograms"]:
        split = [sum(v) for v in zip(*(h["error_codes"][c] for c in ("MISS", "DROP", "FN")),
                                     strict=True)]
        assert split == h["errors"]["FN"], h["condition"]
    header = re.search(r'<div class="hist" id="hist-occlusion">.*?</tr>',
                       (report / "index.html").read_text()).group(0)
    assert all(f">{code}</th>" in header for code in ("MISS", "DROP", "FN"))


def test_identity_metrics_per_sequence_and_in_total(report, world_root):
    """IDF1 / IDP / IDR in metrics.json and on the page, from the tracks the report ran (the
    tracking command's result files, evaluated again here)."""
    from tracker.cli import track
    from tracker.kitti import load_tracking_file
    from tracker.metrics import EvalConfig, evaluate_dirs, evaluate_identity
    from tracker.sequence import Sequence

    metrics = json.loads((report / "metrics.json").read_text())
    identity = metrics["identity"]
    assert identity["mode"] == "2d" and set(identity["per_sequence"]) == {"0000", "0001"}
    out = report.parent / "identity_results"
    assert track.main(["--data", str(world_root), "--dets",
                       str(world_root / "detections" / "sim" / "Car"), "--out", str(out)]) == 0
    evaluation = evaluate_dirs(world_root, out, None, EvalConfig("car"))
    names = ("0000", "0001")
    gt = {n: Sequence(world_root, n).gt for n in names}
    results = {n: load_tracking_file(out / f"{n}.txt") for n in names}
    expected = evaluate_identity(evaluation, gt, results)
    assert identity["total"]["idf1"] == pytest.approx(expected.total.idf1, abs=1e-12)
    for n in names:
        assert identity["per_sequence"][n]["idtp"] == expected.per_sequence[n].idtp
    assert 0 < identity["total"]["idf1"] < 1
    page = (report / "index.html").read_text()
    assert "<th>IDF1 %</th>" in page and f"<td>{100 * expected.total.idf1:.2f}</td>" in page


def test_the_matching_section_is_the_matching_command_on_the_same_data(report, world_root):
    """The report's matching table equals ``python -m tracker.evaluate_matching`` run on the
    same sequences and detections with the run's model (the command, as an independent path)."""
    dets = world_root / "detections" / "sim" / "Car"
    metrics = json.loads((report / "metrics.json").read_text())
    (model,) = metrics["models"]                 # the sample world's model, chosen for sim
    assert Path(model["model_path"]).name == "learned_car_sim.npz"
    command = subprocess.run(
        [sys.executable, "-m", "tracker.evaluate_matching", "--data", str(world_root),
         "--dets", str(dets), "--model", model["model_path"], "--json"],
        capture_output=True, text=True, cwd=REPO, check=True)
    expected = json.loads(command.stdout)
    matching = metrics["matching"]
    assert matching["counts"] == expected["counts"] and matching["counts"]["pairs"] > 0
    assert set(matching["methods"]) == set(expected) - {
        "positive_error", "negative_error", "pooled_error", "thresholds", "counts",
        "trained_on_scored_sequences"}
    for method, values in matching["methods"].items():
        assert values["error_rate"] == pytest.approx(expected[method], abs=1e-12), method
        assert values["pooled_error_rate"] == pytest.approx(expected["pooled_error"][method],
                                                            abs=1e-12), method
        assert values["thresholds"] == pytest.approx(expected["thresholds"][method]), method
    page = (report / "index.html").read_text()
    section = page.split('<section id="matching">')[1].split("</section>")[0]
    assert "match_net" in section and "iou_2d" in section and "<table>" in section
    assert "one threshold %" in section and "best threshold per sequence" in section


@pytest.mark.slow
def test_a_count_link_filters_the_page_in_a_browser(report, browser):
    """Clicked in Chromium, a histogram's error-code count shows that many rows."""
    browser.get((report / "index.html").as_uri())
    rows = browser.find_elements("css selector", "tr.err")
    links = [a for a in browser.find_elements("css selector", "#histograms a.filter")
             if a.get_attribute("data-value2") in ("DROP", "FRAG", "IDS")]
    assert links
    for link in links[:3]:
        browser.execute_script("arguments[0].click()", link)
        shown = [r for r in rows if r.value_of_css_property("display") != "none"]
        assert len(shown) == int(link.text)
        assert all(r.get_attribute("data-error") == link.get_attribute("data-value2")
                   for r in shown)


def test_a_fleet_page_lists_the_sequences_of_lowest_mota(world_root, tmp_path, monkeypatch):
    """Beyond PAGE_SEQUENCES sequences (here 1 of the world's 2) the per-sequence tables show
    those of lowest MOTA and say so; metrics.json still lists every sequence."""
    import workbench.report.sequence_metrics as sequence_metrics

    monkeypatch.setattr(sequence_metrics, "PAGE_SEQUENCES", 1)
    out = tmp_path / "r"
    assert main(["--data", str(world_root), "--dets",
                 str(world_root / "detections" / "sim" / "Car"), "--out", str(out),
                 "--gallery", "0", "--no-blame"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    mota = {n: m["mota"] for n, m in metrics["per_sequence"].items()}
    assert sorted(mota) == ["0000", "0001"] and mota["0000"] != mota["0001"]
    low, high = sorted(mota, key=mota.get)
    html = (out / "index.html").read_text()
    clear = html[html.index('id="clear"'):html.index('id="hota"')]
    assert f'<td class="l">{low}</td>' in clear and f'<td class="l">{high}</td>' not in clear
    assert "The sequence of lowest MOTA of 2, lowest first" in clear
    hota = html[html.index('id="hota"'):]
    hota = hota[:hota.index("</section>")] if "</section>" in hota else hota
    assert f'<td class="l">{low}</td>' in hota and f'<td class="l">{high}</td>' not in hota
