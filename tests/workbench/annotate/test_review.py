"""The review page: a real server process, a real report folder, headless Chromium, SQLite."""

from __future__ import annotations

import sqlite3
import time
from urllib.parse import urlsplit

import pytest

from tests.browser import broken_images, console_errors
from tests.workbench.annotate.conftest import (
    BOGUS_EVENT,
    request,
    run_cli,
    start_server,
    stop_server,
)
from tests.workbench.report_fixture import report_events
from tracker.errors import DataError
from workbench.review.app import ReviewApp
from workbench.review.server import ReviewServer


@pytest.fixture
def server(report, tmp_path, sim_results):
    db = tmp_path / "review.sqlite"
    assert run_cli("--db", str(db), "auto", "--results", str(sim_results)).returncode == 0
    proc, url = start_server(report, db)
    yield url, db
    assert "review server stopped" in stop_server(proc)[0]


def wait_ready(driver, timeout: float = 20) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if driver.execute_script("return document.body.dataset.mwbReady === 'true'"):
            return
        time.sleep(0.05)
    raise AssertionError(f"the review widgets did not come up: {console_errors(driver)}")


def wait_for(driver, script: str, timeout: float = 10):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = driver.execute_script(script)
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for: {script}")


def visible_event_ids(driver) -> list[str]:
    return driver.execute_script(
        "return Array.from(document.querySelectorAll('[data-event-id]'))"
        ".filter(e => e.offsetParent !== null).map(e => e.dataset.eventId)")


@pytest.mark.slow
def test_tag_a_gallery_item_reload_and_find_it_in_sqlite(browser, server):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select

    url, db = server
    browser.get(url)
    wait_ready(browser)
    assert console_errors(browser) == [] and broken_images(browser) == []
    # Every item got its widget: inside it, in a new cell of a row, or right after a link.
    assert browser.execute_script(
        "return Array.from(document.querySelectorAll('[data-event-id]')).every(e => "
        "e.tagName === 'A' ? e.nextElementSibling.classList.contains('mwb-review') "
        ": e.querySelector('.mwb-review') !== null)")
    item = browser.find_element(By.CSS_SELECTOR, "#gallery figure[data-event-id]")
    event_id = item.get_attribute("data-event-id")
    # Automatic tags from `annotate auto` are already shown, as automatic.
    assert item.find_elements(By.CSS_SELECTOR, ".mwb-chip.mwb-auto")
    Select(item.find_element(By.CSS_SELECTOR, "select.mwb-tag")).select_by_value("label-error")
    item.find_element(By.CSS_SELECTOR, "input.mwb-note").send_keys("GT box 20 px too wide")
    item.find_element(By.CSS_SELECTOR, "button.mwb-save").click()
    wait_for(browser, "return document.querySelector('#gallery figure .mwb-chip.mwb-human')")

    browser.refresh()
    wait_ready(browser)
    chips = browser.execute_script(
        "return Array.from(document.querySelectorAll('.mwb-chip.mwb-human'))"
        ".map(c => [c.closest('[data-event-id]').tagName, c.closest('[data-event-id]')"
        ".dataset.eventId, c.dataset.tag, c.textContent])")
    # Shown after the reload on the gallery item and on the error row of the same event.
    assert sorted(c[0] for c in chips) == ["FIGURE", "TR"]
    assert all(c[1] == event_id and c[2] == "label-error" and "20 px too wide" in c[3]
               for c in chips)
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    rows = con.execute("SELECT target, event_id, tag, note, source FROM annotations "
                       "WHERE source = 'human'").fetchall()
    con.close()
    assert rows == [("event", event_id, "label-error", "GT box 20 px too wide", "human")]

    # The filter by tag keeps that event's two items; it survives a reload (in the URL).
    Select(browser.find_element(By.ID, "mwb-filter-tag")).select_by_value("label-error")
    assert visible_event_ids(browser) == [event_id, event_id]
    browser.refresh()
    wait_ready(browser)
    assert visible_event_ids(browser) == [event_id, event_id]
    Select(browser.find_element(By.ID, "mwb-filter-tag")).select_by_value("")
    Select(browser.find_element(By.ID, "mwb-filter-source")).select_by_value("auto")
    auto_shown = set(visible_event_ids(browser))
    assert event_id in auto_shown and BOGUS_EVENT not in auto_shown
    Select(browser.find_element(By.ID, "mwb-filter-source")).select_by_value("")
    Select(browser.find_element(By.ID, "mwb-filter-tag")).select_by_value("__unreviewed__")
    every = browser.execute_script(
        "return Array.from(document.querySelectorAll('[data-event-id]'), e => e.dataset.eventId)")
    # Left to review: every item but the two of the event a human has tagged.
    assert visible_event_ids(browser) == [e for e in every if e != event_id]
    assert len(every) - 2 == len(visible_event_ids(browser))

    # An item whose event is not in errors.csv cannot be tagged.
    stale = browser.find_element(By.CSS_SELECTOR, f"[data-event-id='{BOGUS_EVENT}']")
    assert not stale.find_element(By.CSS_SELECTOR, "button.mwb-save").is_enabled()

    # Removing the human tag from the page removes it from the database.
    Select(browser.find_element(By.ID, "mwb-filter-tag")).select_by_value("")
    item = browser.find_element(By.CSS_SELECTOR, "#gallery figure[data-event-id]")
    item.find_element(By.CSS_SELECTOR, ".mwb-chip.mwb-human .mwb-remove").click()
    wait_for(browser, "return !document.querySelector('.mwb-chip.mwb-human')")
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    assert con.execute("SELECT count(*) FROM annotations WHERE source = 'human'"
                       ).fetchone()[0] == 0
    con.close()
    origin = f"{urlsplit(url).scheme}://{urlsplit(url).netloc}"
    resources = browser.execute_script(
        "return performance.getEntriesByType('resource').map(e => e.name)")
    assert resources and all(r.startswith(origin) for r in resources), resources
    assert console_errors(browser) == []


def test_the_server_checks_every_write(report, tmp_path, world_root, sim_results):
    events = report_events(world_root, sim_results)
    good = events[0]["event_id"]
    db = tmp_path / "checked.sqlite"
    proc, url = start_server(report, db)
    try:
        cases = [
            ({"event_id": BOGUS_EVENT, "tag": "other"}, {}, 400, "not an event of this report"),
            ({"event_id": good, "tag": "nope"}, {}, 400, "unknown tag"),
            ({"event_id": good, "tag": "other", "note": "x" * 3000}, {}, 400, "field note"),
            ({"event_id": good, "tag": "other", "author": "me"}, {}, 400, "unknown field"),
            ({"event_id": good, "tag": "other", "uid": "../../x"}, {}, 400, "field uid"),
            ({"event_id": good, "tag": "other"}, {"Origin": "http://evil.example"}, 403,
             "cross-origin"),
            ({"event_id": good, "tag": "other"}, {"Host": "evil.example:80"}, 403, "Host"),
            ({"event_id": good, "tag": "other"}, {"Content-Type": "text/plain"}, 415,
             "application/json"),
            (b"{not json", {}, 400, "not JSON"),
        ]
        for body, headers, status, message in cases:
            got, payload = request(url, "POST", "/_review/api/tags", body, headers)
            assert (got, message in payload.get("error", "")) == (status, True), (body, payload)
        assert not db.exists()                           # nothing was written, not even a file
        uid = "ab" * 16
        for _ in range(2):                               # a retried save is stored once
            got, payload = request(url, "POST", "/_review/api/tags",
                                   {"event_id": good, "tag": "other", "uid": uid})
            assert got == 201 and [t["tag"] for t in payload["tags"]] == ["other"]
        got, payload = request(url, "GET", "/../../etc/passwd")
        assert got in (403, 404)
    finally:
        stop_server(proc)
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    assert con.execute("SELECT uid, event_id FROM annotations").fetchall() == [(uid, good)]
    con.close()


def test_the_server_binds_loopback_and_refuses_other_binds_without_bind(report, tmp_path):
    app = ReviewApp.from_report(report, tmp_path / "x.sqlite", None, None)
    with pytest.raises(DataError, match="--bind 0.0.0.0"):
        ReviewServer(app, "0.0.0.0", 0)
    server = ReviewServer(app, port=0)
    try:
        assert server.server_address[0] == "127.0.0.1"
    finally:
        server.server_close()


@pytest.mark.parametrize("broken, message", [
    ("no errors.csv", "errors.csv: not found"),
    ("no event_id column", "errors.csv:1: no event_id column"),
    ("no data root", "names no data_root: pass --data"),
])
def test_a_report_that_breaks_the_contract_is_refused_clearly(report, tmp_path, broken,
                                                              message):
    import shutil

    folder = tmp_path / "broken"
    shutil.copytree(report, folder)
    if broken == "no errors.csv":
        (folder / "errors.csv").unlink()
    elif broken == "no event_id column":
        (folder / "errors.csv").write_text("id,seq\n1,0000\n")
    else:
        (folder / "metrics.json").write_text("{}")
    result = run_cli("--report", str(folder), "--port", "0", module="workbench.review",
                     timeout=60)
    assert result.returncode == 2 and message in result.stderr, result.stderr
