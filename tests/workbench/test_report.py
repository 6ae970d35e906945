"""python -m workbench.report on a small simulated world: sections, data files, comparison, page."""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from tests.browser import broken_images, console_errors
from tracker.metrics import EvalConfig, evaluate_dirs
from workbench.analysis.histograms import CONDITION_NAMES
from workbench.report.cli import main

REPO = Path(__file__).resolve().parents[2]
SECTIONS = ("summary", "clear", "hota", "matching", "histograms", "blame", "tags", "margins",
            "gallery", "errors")


def _report(world_root: Path, out: Path, *extra: str) -> Path:
    dets = world_root / "detections" / "sim" / "Car"
    code = main(["--data", str(world_root), "--dets", str(dets), "--out", str(out),
                 "--gallery", "2", *extra])
    assert code == 0
    return out


@pytest.fixture(scope="module")
def report_dir(world_root, tmp_path_factory) -> Path:
    return _report(world_root, tmp_path_factory.mktemp("report"))


@pytest.fixture(scope="module")
def results_dir(world_root, tmp_path_factory) -> Path:
    """The same run's tracks through the tracking command (an independent path to the
    evaluation)."""
    from tracker.cli import track

    out = tmp_path_factory.mktemp("results")
    assert track.main(["--data", str(world_root), "--dets",
                       str(world_root / "detections" / "sim" / "Car"), "--out", str(out)]) == 0
    return out


def _csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_report_has_every_section_and_its_files(report_dir, capsys):
    page = (report_dir / "index.html").read_text()
    for section in SECTIONS:
        assert f'<section id="{section}">' in page
    for name in CONDITION_NAMES:
        assert (report_dir / f"hist_{name}.png").stat().st_size > 1000
    for name in ("blame", "oracles", "hota_2d", "hota_3d", "margins"):
        assert (report_dir / f"{name}.png").is_file()
    images = re.findall(r'<img src="([^"]+)"', page)
    assert images and all((report_dir / src).is_file() for src in images)
    assert any(src.startswith("gallery/") for src in images)
    assert "http://" not in page and "https://" not in page        # self-contained
    metrics = json.loads((report_dir / "metrics.json").read_text())
    assert metrics["baseline_reproduced"] is True
    assert set(metrics["oracle_mota"]) == {"none", "detector", "matching", "entry_exit", "all"}
    assert metrics["oracle_mota"]["none"] == pytest.approx(metrics["total"]["mota"])
    assert metrics["hota"]["2d"]["total"]["hota"] > 0 and metrics["hota"]["3d"]["total"]["hota"] > 0


def test_histogram_counts_add_up_to_the_totals(report_dir):
    metrics = json.loads((report_dir / "metrics.json").read_text())
    total = metrics["total"]
    errors = _csv(report_dir / "errors.csv")
    by_kind = Counter(r["kind"] for r in errors)
    assert (by_kind["FP"], by_kind["FN"], by_kind["IDS"], by_kind["FRAG"]) == \
        (total["fp"], total["fn"], total["ids"], total["frag"])
    n_detections = None
    for h in metrics["histograms"]:
        for kind in ("FP", "FN", "IDS", "FRAG"):
            assert sum(h["errors"][kind]) == total[kind.lower()], (h["condition"], kind)
        n_detections = n_detections or sum(h["detections"])
        assert sum(h["detections"]) == n_detections           # every condition, every row
        assert sum(h["link_errors"]) <= sum(h["links"])
        # The bins of errors.csv are the histogram's bins.
        column = Counter(r[f"bin_{h['condition']}"] for r in errors if r["kind"] == "FN")
        assert [column.get(b, 0) for b in h["bins"]] == h["errors"]["FN"]
    assert n_detections > 0


def test_errors_csv_has_one_row_per_event_of_the_evaluation(report_dir, results_dir,
                                                            world_root):
    evaluation = evaluate_dirs(world_root, results_dir, None, EvalConfig("car"))
    records = evaluation.records.of_kind("FP", "FN", "IDS")
    expected = Counter(zip(records.sequence.tolist(), records.frame.tolist(),
                           records.kind.tolist(), records.gt_id.tolist(),
                           records.track_id.tolist(), strict=True))
    rows = [r for r in _csv(report_dir / "errors.csv") if r["kind"] in ("FP", "FN", "IDS")]
    got = Counter((r["sequence"], int(r["frame"]), r["kind"], int(r["gt_id"]),
                   int(r["track_id"])) for r in rows)
    assert got == expected and sum(expected.values()) > 0
    ids = [r["event_id"] for r in _csv(report_dir / "errors.csv")]
    assert len(set(ids)) == len(ids)
    assert all(r["blame"] for r in rows)                   # blame for every event


@pytest.mark.slow
def test_compare_with_itself_reports_no_change(report_dir, results_dir, world_root, tmp_path):
    again = _report(world_root, tmp_path / "again", "--compare", str(report_dir))
    compare = json.loads((again / "metrics.json").read_text())["compare"]
    assert compare["changed"] is False and compare["fixed"] == 0 and compare["introduced"] == 0
    assert compare["deltas"] and all(d["delta"] == 0 for d in compare["deltas"].values())
    # A folder of result files works too (evaluated on the same data), and saved results are
    # reported without blame.
    saved = _report(world_root, tmp_path / "saved", "--results", str(results_dir), "--compare",
                    str(results_dir), "--no-images")
    metrics = json.loads((saved / "metrics.json").read_text())
    assert metrics["compare"]["changed"] is False and metrics["blame"] is None
    assert "No blame" in (saved / "index.html").read_text()


@pytest.mark.slow
def test_compare_finds_the_errors_a_run_fixes(report_dir, results_dir, world_root, tmp_path):
    """Drop every box of one track from the results: its frames' errors change, and the
    comparison lists them event by event."""
    other = tmp_path / "other"
    other.mkdir()
    for path in results_dir.glob("*.txt"):
        lines = path.read_text().splitlines()
        if path.stem == "0000":
            lines = [line for line in lines if line.split()[1] != lines[0].split()[1]]
        (other / path.name).write_text("\n".join(lines) + "\n")
    out = _report(world_root, tmp_path / "vs", "--compare", str(other), "--no-blame",
                  "--no-images")
    compare = json.loads((out / "metrics.json").read_text())["compare"]
    assert compare["changed"] is True and compare["fixed"] > 0      # its FNs are fixed here
    assert compare["deltas"]["fn"]["delta"] < 0


@pytest.mark.slow
def test_page_renders_in_headless_chromium(report_dir, browser):
    browser.get((report_dir / "index.html").as_uri())
    assert broken_images(browser) == []
    assert console_errors(browser) == []
    items = browser.find_elements("css selector", "figure.item")
    rows = browser.find_elements("css selector", "tr.err")
    csv_ids = {r["event_id"] for r in _csv(report_dir / "errors.csv")}
    assert items and {i.get_attribute("data-event-id") for i in items} <= csv_ids
    assert len(rows) == len(csv_ids)
    for element in items[:3] + rows[:3]:
        assert element.get_attribute("data-seq") and element.get_attribute("data-frame")
    # A histogram bin link filters the error table to its rows.
    link = browser.find_element("css selector", "#histograms a.filter")
    attr, value = link.get_attribute("data-attr"), link.get_attribute("data-value")
    browser.execute_script("arguments[0].click()", link)
    shown = [r for r in rows if r.value_of_css_property("display") != "none"]
    assert shown and len(shown) < len(rows)
    assert all(r.get_attribute(attr) == value for r in shown)
    assert console_errors(browser) == []


def test_importing_the_report_loads_no_plotting_or_viewer():
    code = ("import sys, workbench.report.cli, workbench.report.build, workbench.report.page, "
            "workbench.analysis.pipeline; print(sorted(m for m in ('matplotlib', 'rerun') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]"


@pytest.mark.slow
def test_report_groups_failures_by_tag_with_the_human_auto_split(world_root, report_dir,
                                                                  results_dir, tmp_path):
    """Tags from the annotation store: two human tags on error events of this run and the
    automatic tags of the run; the page groups failures by tag, the rows carry their tags."""
    from workbench.annotate.cli import main as annotate

    db = tmp_path / "tags.sqlite"
    events = [r["event_id"] for r in _csv(report_dir / "errors.csv") if r["kind"] == "FN"][:2]
    for event in events:
        assert annotate(["add", "--db", str(db), "--data", str(world_root), "--event", event,
                         "--tag", "occlusion", "--note", "behind the truck"]) == 0
    assert annotate(["auto", "--db", str(db), "--data", str(world_root), "--results",
                     str(results_dir)]) == 0
    out = _report(world_root, tmp_path / "tagged", "--db", str(db), "--no-blame")
    payload = json.loads((out / "metrics.json").read_text())["annotations"]
    assert payload["by_tag"]["occlusion"]["human"] == 2
    assert payload["split"]["human"] == 2
    assert payload["split"]["auto_only"] + payload["split"]["untagged"] + 2 == \
        payload["split"]["events"]
    page = (out / "index.html").read_text()
    assert '<section id="tags">' in page
    for event in events:
        row = re.search(rf'<tr class="err"[^>]*data-event-id="{re.escape(event)}"[^>]*>', page)
        assert row and 'data-tag-occlusion="1"' in row.group(0)
    # Without a database the section says how to make tags, and nothing is written anywhere.
    plain = (report_dir / "index.html").read_text()
    assert "workbench.annotate" in plain and "data-tag-" not in plain


@pytest.mark.slow
def test_report_folder_is_whole_or_absent(world_root, tmp_path, monkeypatch, capsys):
    """A non-empty folder that is not a report is refused untouched; a failing run leaves the
    previous report as it was and no temporary folder; a second run replaces the first."""
    from workbench.report import write

    other = tmp_path / "notes"
    other.mkdir()
    (other / "mine.txt").write_text("keep")
    assert main(["--data", str(world_root), "--out", str(other)]) == 2
    assert "not an output of this project's commands" in capsys.readouterr().err
    assert [p.name for p in other.iterdir()] == ["mine.txt"]

    out = _report(world_root, tmp_path / "report", "--no-blame")
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}

    def disk_full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(write.gallery_module, "render", disk_full)
    dets = world_root / "detections" / "sim" / "Car"
    assert main(["--data", str(world_root), "--dets", str(dets), "--out", str(out)]) == 2
    assert "No space left" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes", "report"]

    monkeypatch.undo()
    # Something put into a report (another report, notes) keeps it from being replaced ...
    (out / "kitti").mkdir()
    (out / "kitti" / "index.html").write_text("a nested report")
    assert main(["--data", str(world_root), "--out", str(out), "--no-blame"]) == 2
    assert "holds kitti, which python -m workbench.report did not write" in \
        capsys.readouterr().err
    assert (out / "kitti" / "index.html").read_text() == "a nested report"
    # ... and once it is moved out, the next run replaces the report (its own) without asking.
    shutil.rmtree(out / "kitti")
    (out / "index.html").write_text("from an older report")
    _report(world_root, out, "--no-blame")
    assert (out / "index.html").read_text() != "from an older report"


# ------------------------------------------------------- a newcomer's mistakes (issue 19)
def test_the_runs_manifest_gives_the_class_and_the_sequences(world_root, tmp_path, capsys):
    """--results of a Pedestrian run over 0001 only, without --cls or --seqs: reported as
    Pedestrian over 0001 (it was scored as Car over every labelled sequence: every car
    missed, or 'result file not found'); a --cls or --seqs contradicting the run is refused
    naming both, before anything is written."""
    from tracker.cli.track import main as track_main

    run = tmp_path / "ped"
    assert track_main(["--data", str(world_root), "--dets",
                       str(world_root / "detections" / "sim" / "Pedestrian"), "--cls",
                       "pedestrian", "--seqs", "0001", "--out", str(run)]) == 0
    out = tmp_path / "report"
    fast = ["--no-images", "--gallery", "0"]
    assert main(["--data", str(world_root), "--results", str(run), "--out", str(out),
                 *fast]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["class"] == "Pedestrian" and metrics["sequences"] == ["0001"]
    expected = evaluate_dirs(world_root, run, ["0001"], EvalConfig("pedestrian")).total
    assert metrics["total"]["fn"] == expected.fn and metrics["total"]["fp"] == expected.fp
    capsys.readouterr()
    for extra, words in ((["--cls", "Car"], ["--cls Car contradicts", "tracked Pedestrian"]),
                         (["--seqs", "0000"], ["--seqs: 0000 not in the run", "lists 0001"])):
        assert main(["--data", str(world_root), "--results", str(run), "--out",
                     str(tmp_path / "refused"), *extra]) == 2
        err = capsys.readouterr().err
        assert all(w in err for w in words) and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "refused").exists()


def test_detections_of_another_class_and_a_misspelt_data_folder_are_one_line(world_root,
                                                                            tmp_path):
    """Pedestrian detections with the default --cls Car listed every car as an FN event
    (exit 0); ``--data ../shared/kiti`` said 'no sequences'. Both: exit 2, one line."""
    from tracker.kitti import load_detections

    env = {k: v for k, v in os.environ.items() if k != "RERUN"}
    dets = world_root / "detections" / "sim" / "Pedestrian"
    held = sum(len(load_detections(p)) for p in sorted(dets.glob("*.txt")))
    cases = ((["--data", str(world_root), "--dets", str(dets)],
              f"--dets {dets} (2 sequences): no Car detection (the files hold Pedestrian "
              f"{held}); pass --cls Pedestrian"),
             (["--data", str(tmp_path / "kiti")], f"--data {tmp_path / 'kiti'}: no such folder"))
    for args, expected in cases:
        proc = subprocess.run([sys.executable, "-m", "workbench.report", *args, "--out",
                               str(tmp_path / "out")], cwd=REPO, env=env, capture_output=True,
                              text=True, timeout=120)
        assert proc.returncode == 2, proc.stderr[-2000:]
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"error: {expected}"), proc.stderr
    assert not (tmp_path / "out").exists()


def test_a_report_without_any_labelled_object_of_the_class_says_n_a(kitti_root, tmp_path,
                                                                     capsys):
    """KITTI 0017 has Car detections and no Car label: the oracle runs' MOTA is undefined,
    and the page says so instead of the command failing while it draws (it did, exit 1)."""
    out = tmp_path / "r17"
    assert main(["--data", str(kitti_root), "--seqs", "0017", "--out", str(out),
                 "--no-images"]) == 0, capsys.readouterr().err
    assert (out / "oracles.png").is_file()
    oracles = json.loads((out / "metrics.json").read_text())["oracle_mota"]
    assert oracles and all(value is None for value in oracles.values())
