"""From a report row to the viewer at that frame: the links of a real report, the review server
that answers them (a real process: it renders the recording with the replay, registers it in a
local Rerun DB and redirects to rerun's web viewer), and a click in headless Chromium that lands
on the recording at the event's frame, paused, its error box selected.

The report is ``python -m workbench.report`` on the small simulated world
(tests/workbench/conftest.py); the error box a link selects is checked against the recording the
server rendered, read back with rerun's own reader (the box's ``event_id`` attribute).
"""

from __future__ import annotations

import csv
import time
import urllib.request
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import parse_qs, unquote, urlsplit

import numpy as np
import pytest

from tests.workbench.annotate.conftest import request, start_server, stop_server
from workbench.analysis.errors import box_groups, box_instances

RENDER_TIMEOUT_S = 240


# ------------------------------------------------------------------------------ box numbers
def test_an_ids_and_a_frag_of_one_object_share_a_box_and_boxes_count_per_frame():
    """Hand-made events of two sequences: per (sequence, frame), one box per GT object (an IDS
    and its FRAG together, the IDS first), each FP its own, numbered by first appearance."""
    sequence = ["0000", "0000", "0000", "0000", "0001", "0000", "0000"]
    frame = [5, 5, 5, 5, 5, 6, 5]
    error = ["FP", "FRAG", "MISS", "IDS", "FP", "FP", "FP"]
    gt_id = [-1, 22, 7, 22, -1, -1, -1]
    assert box_instances(sequence, frame, error, gt_id).tolist() == [0, 1, 2, 1, 0, 0, 3]
    # The group of the switch lists the IDS first (the box takes its colour and label).
    assert box_groups(np.array(error[:4]), np.array(gt_id[:4])) == [[0], [3, 1], [2]]
    assert box_instances([], [], [], []).tolist() == []


# ------------------------------------------------------------------------- a real report
@pytest.fixture(scope="module")
def real_report(world_root, tmp_path_factory) -> Path:
    from workbench.report.cli import main

    out = tmp_path_factory.mktemp("viewer_report") / "report"
    assert main(["--data", str(world_root), "--dets",
                 str(world_root / "detections" / "sim" / "Car"), "--out", str(out),
                 "--gallery", "1"]) == 0
    return out


class _Links(HTMLParser):
    """Every viewer link (``a.viewer``) with the report item it sits in: the closest enclosing
    element with a ``data-event-id`` (an error row, a gallery item, a decision row)."""

    def __init__(self):
        super().__init__()
        self.stack: list[tuple[str, dict]] = []
        self.links: list[tuple[dict, dict | None, str]] = []   # (link, item, section id)

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "a" and "viewer" in (attrs.get("class") or "").split():
            item = next((a for _, a in reversed(self.stack) if "data-event-id" in a), None)
            section = next((a["id"] for t, a in reversed(self.stack)
                            if t == "section" and "id" in a), "")
            self.links.append((attrs, item, section))
        if tag not in ("img", "br", "input", "meta", "link"):
            self.stack.append((tag, attrs))

    def handle_endtag(self, tag):
        while self.stack:
            if self.stack.pop()[0] == tag:
                break


def _rows(report: Path) -> list[dict[str, str]]:
    with (report / "errors.csv").open(newline="") as f:
        return list(csv.DictReader(f))


def test_every_error_row_and_gallery_item_links_to_its_frame_and_box(real_report):
    parser = _Links()
    parser.feed((real_report / "index.html").read_text())
    rows = {r["event_id"]: r for r in _rows(real_report)}
    boxes = dict(zip(rows, box_instances(*(np.array([r[c] for r in rows.values()])
                                           for c in ("sequence", "frame", "error", "gt_id"))
                                         ).tolist(), strict=True))
    by_item: dict[str, list[dict]] = {}
    for link, item, _ in parser.links:
        href = urlsplit(link["href"])
        assert href.path == "_review/view" and not href.netloc      # relative to the server
        query = {k: v[0] for k, v in parse_qs(href.query).items()}
        assert (query["seq"], query["frame"]) == (link["data-seq"], link["data-frame"])
        if item is not None:
            event = item["data-event-id"]
            assert (query["seq"], int(query["frame"]), int(query["box"])) == \
                (rows[event]["sequence"], int(rows[event]["frame"]), boxes[event]), event
            by_item.setdefault(event, []).append(item)
    page = (real_report / "index.html").read_text()
    # One link in every error row, one in every gallery item.
    assert sum(1 for items in by_item.values() for i in items
               if i.get("class") == "err") == len(rows) == page.count('<tr class="err"')
    gallery = sum(1 for _, item, section in parser.links
                  if item is not None and item.get("class") == "item")
    assert gallery == page.count('<figure class="item"') > 0
    # The summary's first of each kind and the blame cells link too.
    sections = {section for _, _, section in parser.links}
    assert {"summary", "errors", "gallery"} <= sections, sections


# --------------------------------------------------------------------------- the server
def _wait_ready(base: str, sequence: str) -> dict:
    deadline = time.monotonic() + RENDER_TIMEOUT_S
    while True:
        status, body = request(base, "GET", f"/_review/api/recordings/{sequence}")
        assert status == 200, body
        if body["state"] == "ready":
            return body
        assert body["state"] == "rendering", body
        assert time.monotonic() < deadline, body
        time.sleep(0.5)


def _location(base: str, path: str) -> tuple[int, str | None, bytes]:
    import http.client

    parts = urlsplit(base)
    con = http.client.HTTPConnection(parts.hostname, parts.port, timeout=60)
    con.request("GET", path)
    response = con.getresponse()
    body = response.read()
    con.close()
    return response.status, response.getheader("Location"), body


def _chosen_event(report: Path) -> dict[str, str]:
    """An ID switch when the run has one (the event the issue's user looked for), else a
    FRAG, else the first event; among them one whose box is not the frame's first."""
    rows = _rows(report)
    boxes = box_instances(*(np.array([r[c] for r in rows])
                            for c in ("sequence", "frame", "error", "gt_id")))
    for code in ("IDS", "FRAG", "DROP", "FP", "MISS", "FN"):
        picked = [(int(k), r) for k, r in zip(boxes, rows, strict=True) if r["error"] == code]
        if picked:
            k, row = max(picked, key=lambda p: p[0])
            return {**row, "box": str(k)}
    raise AssertionError("the report has no events")


@pytest.mark.slow
def test_a_viewer_link_renders_registers_and_redirects_to_the_frame(real_report, tmp_path):
    """The real server, no browser: the first request of a sequence starts the replay and
    answers its progress page; once ready, the same link is a redirect to the local web viewer
    on the catalog's segment of that recording, at the frame, the box selected; the recording
    it rendered has the event on that box at that frame; every address is 127.0.0.1."""
    from tests.workbench.rrd import column

    event = _chosen_event(real_report)
    sequence, frame, box = event["sequence"], int(event["frame"]), int(event["box"])
    recordings = tmp_path / "recordings"
    proc, base = start_server(real_report, tmp_path / "review.sqlite", "--recordings",
                              str(recordings), "--no-selection")
    try:
        path = f"/_review/view?seq={sequence}&frame={frame}&box={box}"
        status, location, body = _location(base, path)
        assert status == 200 and location is None and b"Rendering the recording" in body
        _wait_ready(base, sequence)
        status, location, _ = _location(base, path)
        assert status == 302, status
        page = urlsplit(location)
        assert page.hostname == "127.0.0.1" and page.port != urlsplit(base).port
        data = unquote(parse_qs(page.query)["url"][0])
        catalog = urlsplit(data)
        assert catalog.scheme == "rerun+http" and catalog.hostname == "127.0.0.1"
        assert catalog.path.startswith("/dataset/")
        assert parse_qs(catalog.query) == {"segment_id": [f"seq-{sequence}"]}
        assert catalog.fragment == f"when=frame@{frame}&selection=/world/ego/errors[#{box}]"
        html = urllib.request.urlopen(f"{page.scheme}://{page.netloc}/", timeout=30).read()
        assert b"<html" in html.lower() or b"<!doctype html" in html.lower()
        # The catalog serves that recording as that segment.
        from rerun.catalog import CatalogClient

        client = CatalogClient(f"rerun+http://{catalog.netloc}")
        dataset = next(d for d in client.datasets() if catalog.path.endswith(str(d.id)))
        assert dataset.segment_ids() == [f"seq-{sequence}"]
        # The box the link selects is the event's in the recording the server rendered.
        rrd = recordings / f"{sequence}.rrd"
        cells = dict(column(rrd, "/world/ego/errors", "event_id"))
        assert event["event_id"] in cells[frame][box].split(" "), (cells[frame], event)
        # A link to another frame without a box selects nothing; bad links say why.
        status, location, _ = _location(base, f"/_review/view?seq={sequence}&frame=0")
        assert status == 302 and unquote(location).endswith("#when=frame@0"), location
        for bad, code in ((f"/_review/view?seq={sequence}&frame=x", 400),
                          (f"/_review/view?seq={sequence}&frame=1&box=-1", 400),
                          ("/_review/view?seq=9999&frame=1", 400),
                          ("/_review/recordings/9999.rrd", 404)):
            status, body = request(base, "GET", bad)
            assert status == code and "error" in body, (bad, status, body)
        status, raw = request(base, "GET", f"/_review/recordings/{sequence}.rrd")
        assert status == 200 and raw[:4] == b"RRF2" and len(raw) == rrd.stat().st_size
    finally:
        stop_server(proc)


@pytest.mark.slow
def test_a_click_on_an_error_row_opens_the_viewer_at_its_frame_paused_on_its_box(
        real_report, tmp_path, browser):
    """Headless Chromium on the served report: a click on an error row's viewer link opens a
    tab that shows the rendering's progress, then rerun's web viewer on that recording; the
    viewer (read through the server's ``rerun mcp`` child) is at the row's frame, paused, and
    its selection is the row's error box, which the server maps back to the row's event."""
    from selenium.webdriver.common.by import By

    event = _chosen_event(real_report)
    sequence, frame = event["sequence"], int(event["frame"])
    proc, base = start_server(real_report, tmp_path / "review.sqlite", "--recordings",
                              str(tmp_path / "recordings"))
    first_tab = browser.current_window_handle
    try:
        browser.get(base)
        row = browser.find_element(By.CSS_SELECTOR, f"tr.err[data-event-id='{event['event_id']}']")
        link = row.find_element(By.CSS_SELECTOR, "a.viewer")
        assert link.get_attribute("data-box") == event["box"]
        clicked = time.monotonic()
        browser.execute_script("arguments[0].scrollIntoView(); arguments[0].click()", link)
        deadline = clicked + 20
        while len(browser.window_handles) < 2:
            assert time.monotonic() < deadline, "the link opened no tab"
            time.sleep(0.1)
        browser.switch_to.window(next(h for h in browser.window_handles if h != first_tab))
        # The progress page, then the viewer once the replay is done.
        deadline = clicked + RENDER_TIMEOUT_S
        while True:
            page = urlsplit(browser.current_url)
            if page.port != urlsplit(base).port and "url" in parse_qs(page.query):
                break                      # the viewer's page (it rewrites its own address)
            assert time.monotonic() < deadline, browser.current_url
            time.sleep(0.2)
        rendered = time.monotonic()
        assert page.hostname == "127.0.0.1", browser.current_url
        data = urlsplit(parse_qs(page.query)["url"][0])
        assert parse_qs(data.query) == {"segment_id": [f"seq-{sequence}"]}, data
        assert sorted(data.fragment.split("&")) == [
            f"selection=/world/ego/errors[#{event['box']}]", f"when=frame@{frame}"], data
        # The viewer itself: at the frame, paused, the box selected (GET /_review/api/selection).
        deadline = time.monotonic() + 180
        while True:
            status, selection = request(base, "GET", "/_review/api/selection", timeout=60)
            assert status == 200, selection
            if selection.get("available") and selection.get("frame") == frame and \
                    selection.get("events"):
                break
            assert time.monotonic() < deadline, selection
            time.sleep(1.0)
        shown = time.monotonic()
        assert selection["sequence"] == sequence
        assert selection["play_state"] == "PLAY_STATE_PAUSED", selection
        assert selection["items"] == [{"entity": {"entity_path": "/world/ego/errors",
                                                  "instance": event["box"]}}], selection
        assert event["event_id"] in selection["events"], selection
        print(f"click -> viewer page {rendered - clicked:.1f} s (replay on first use), "
              f"-> frame {frame} shown with its box selected {shown - clicked:.1f} s")
        # Back on the report: its "viewer selection" bar offers the selected box's event to tag,
        # and a tag saved there is the event's (the same store as every other widget).
        from selenium.webdriver.support.ui import Select

        browser.switch_to.window(first_tab)
        browser.find_element(By.ID, "mwb-selection-button").click()
        item = f"#mwb-selection [data-selected-event='{event['event_id']}']"
        deadline = time.monotonic() + 60
        while not browser.find_elements(By.CSS_SELECTOR, item):
            assert time.monotonic() < deadline, browser.find_element(
                By.ID, "mwb-selection").text
            time.sleep(0.2)
        bar = browser.find_element(By.CSS_SELECTOR, item)
        Select(bar.find_element(By.CSS_SELECTOR, "select.mwb-tag")).select_by_value("occlusion")
        bar.find_element(By.CSS_SELECTOR, "button.mwb-save").click()
        deadline = time.monotonic() + 30
        while True:
            status, state = request(base, "GET", "/_review/api/state")
            tags = [t["tag"] for t in state["events"].get(event["event_id"], [])
                    if t["source"] == "human"]
            if tags:
                break
            assert time.monotonic() < deadline, state["events"].get(event["event_id"])
            time.sleep(0.2)
        assert tags == ["occlusion"]
    finally:
        for handle in browser.window_handles:       # the session's browser: one tab again
            if handle != first_tab:
                browser.switch_to.window(handle)
                browser.close()
        browser.switch_to.window(first_tab)
        stop_server(proc)
