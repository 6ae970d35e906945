"""Replay: real recordings written and read back with rerun's own API (what the viewer shows).

Three recordings, each made once per module: real KITTI 0020 detections-only (no images, LIDAR
or oxts; frames 0-59, which hold FRAG events), the rendered sample world (frames 0-29, full
LIDAR density on disk, the default density in the recording) and the small test world with
every LIDAR point. A real headless browser opens the detections-only one in rerun's own web
viewer.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from rerun.chunk import RrdReader

from tests.workbench.rrd import column, entity_paths, rows_per_frame, scalar_series
from workbench.analysis.events import ERROR_CODES
from workbench.analysis.explain import CAUSES
from workbench.palette import GT_COLOUR, legend
from workbench.replay.cli import main
from workbench.replay.rerun_log import pack_rgba

REPO = Path(__file__).resolve().parents[2]
KITTI_FRAMES = range(20, 80)     # holds every error kind of 0020 (MISS, DROP, FN, FP, FRAG)
SAMPLE_FRAMES = range(0, 30)


@pytest.fixture(autouse=True)
def rerun_enabled(monkeypatch):
    monkeypatch.delenv("RERUN", raising=False)      # RERUN=off would silently write nothing


@pytest.fixture(scope="module")
def kitti_rrd(tmp_path_factory, kitti_root) -> Path:
    """Detections-only data: sequence 0020 (the issue's example), frames 20-79."""
    rrd = tmp_path_factory.mktemp("replay") / "kitti.rrd"
    assert main(["--data", str(kitti_root), "--seq", "0020", "--frames",
                 f"{KITTI_FRAMES.start}:{KITTI_FRAMES.stop}", "--save", str(rrd)]) == 0
    return rrd


@pytest.fixture(scope="module")
def kitti_run(kitti_root):
    """The same run, prepared independently of the replay (the expected values)."""
    from tracker.sequence import Sequence
    from workbench.analysis.pipeline import analyse_sequence
    from workbench.analysis.run import prepare_run

    seq = Sequence(kitti_root, "0020", kitti_root / "detections" / "pointrcnn" / "Car")
    run = prepare_run(seq, "Car")
    return run, analyse_sequence(run, run.evaluation.config, run.model, blame=False,
                                 images=False, decision_margins=False).errors


@pytest.fixture(scope="module")
def sample_rrd(tmp_path_factory) -> Path:
    """The rendered sample world (sequence 0000: LIDAR, images, oxts) at default settings."""
    from workbench.sim.sample_data import ensure_sample_data

    rrd = tmp_path_factory.mktemp("replay") / "sample.rrd"
    assert main(["--data", str(ensure_sample_data()), "--seq", "0000", "--frames",
                 f"{SAMPLE_FRAMES.start}:{SAMPLE_FRAMES.stop}", "--save", str(rrd)]) == 0
    return rrd


def static_rows(rrd: Path, entity: str) -> int:
    return sum(chunk.num_rows for chunk in RrdReader(rrd).store().stream()
               if chunk.entity_path == entity and chunk.is_static)


# --------------------------------------------------------------------- the error log (defect 1)
@pytest.mark.parametrize("name", ["kitti_rrd", "sample_rrd"])
def test_the_error_log_has_its_temporal_rows_and_nothing_static_shadows_them(name, request):
    rrd = request.getfixturevalue(name)
    # Static rows of an entity shadow its temporal rows in the viewer: the log must have none.
    assert static_rows(rrd, "/errors/log") == 0
    levels = column(rrd, "/errors/log", "TextLog:level")
    error_rows = [lvl for _, cell in levels for lvl in cell if lvl in ERROR_CODES]
    assert len(error_rows) > 20
    table = column(rrd, "/errors/table", "event_id")
    assert len(table) == len(error_rows)                  # one table row per log row


def test_detections_only_log_matches_the_explained_errors(kitti_rrd, kitti_run):
    run, ex = kitti_run
    frame = ex.records.frame
    in_range = (frame >= KITTI_FRAMES.start) & (frame < KITTI_FRAMES.stop)
    logged = [(f, t) for f, cell in column(kitti_rrd, "/errors/log", "TextLog:text")
              for t in cell]
    notices = [t for _, t in logged if "has no" in t]
    assert len(notices) == 1 and "velodyne" in notices[0] and "image_02" in notices[0]
    errors = [(f, t) for f, t in logged if "has no" not in t]
    assert len(errors) == in_range.sum()
    assert sorted(t.split(" | ")[0] for _, t in errors) == sorted(ex.line[in_range])
    assert {f for f, _ in errors} == set(frame[in_range].tolist())


def test_every_fn_ids_frag_row_names_its_cause_and_ids(kitti_rrd, sample_rrd):
    for rrd in (kitti_rrd, sample_rrd):
        texts = [t for _, cell in column(rrd, "/errors/log", "TextLog:text") for t in cell]
        levels = [lv for _, cell in column(rrd, "/errors/log", "TextLog:level") for lv in cell]
        for text, level in zip(texts, levels, strict=True):
            if level in ("MISS", "DROP", "FN"):
                assert text.startswith("FN gt ") and ("det " in text or "no detection" in text)
                assert ("detector missed" in text) == (level == "MISS"), text
                assert ("dropped by the tracker" in text or "post-processing" in text) == \
                    (level == "DROP"), text
            if level in ("IDS", "FRAG"):
                assert text.startswith(f"{level} gt ") and "track " in text
                assert "det " in text and ("link" in text or "filled in" in text), text
        # One box per object and frame: an IDS and its FRAG share one, their causes joined.
        causes = [c for _, cell in column(rrd, "/world/ego/errors", "cause") for joined in cell
                  for c in joined.split(" + ")]
        assert causes and set(causes) <= set(CAUSES)
    levels = {lv for _, cell in column(kitti_rrd, "/errors/log", "TextLog:level") for lv in cell}
    assert {"MISS", "DROP", "FP", "FRAG"} <= levels


def test_dropped_detections_are_their_own_error_kind(sample_rrd, kitti_rrd):
    kinds = {name: {k for _, cell in column(rrd, "/world/ego/errors", "error") for k in cell}
             for name, rrd in (("sample", sample_rrd), ("kitti", kitti_rrd))}
    assert {"MISS", "DROP"} <= kinds["kitti"] and "MISS" in kinds["sample"]
    # Every DROP box names the detection that was dropped; that detection was left out by the
    # LP (lp_value 0) and belongs to no track. On both recordings (the sample's model drops no
    # true detection in sequence 0000: its drops are KITTI's).
    checked = {}
    for name, rrd in (("sample", sample_rrd), ("kitti", kitti_rrd)):
        det_ids = dict(column(rrd, "/world/ego/errors", "det_id"))
        detections = {f: (dict(zip(ids, lp, strict=True)), dict(zip(ids, tr, strict=True)))
                      for (f, ids), (_, lp), (_, tr) in zip(
                          column(rrd, "/world/ego/detections", "det_id"),
                          column(rrd, "/world/ego/detections", "lp_value"),
                          column(rrd, "/world/ego/detections", "track_id"), strict=True)}
        checked[name] = 0
        for frame, cell in column(rrd, "/world/ego/errors", "error"):
            for kind, det in zip(cell, det_ids[frame], strict=True):
                if kind == "DROP":
                    lp, track = detections[frame]
                    assert lp[det] == 0 and track[det] == -1
                    checked[name] += 1
    assert checked["kitti"] > 5, checked


# ------------------------------------------------------------------- the chain of ids (defect 2)
def test_detections_carry_their_track_id_and_tracks_their_detection(kitti_rrd, sample_rrd):
    for rrd in (kitti_rrd, sample_rrd):
        det_ids = dict(column(rrd, "/world/ego/detections", "det_id"))
        det_tracks = dict(column(rrd, "/world/ego/detections", "track_id"))
        track_ids = dict(column(rrd, "/world/ego/tracks", "track_id"))
        track_dets = dict(column(rrd, "/world/ego/tracks", "det_id"))
        tracked = 0
        for frame, ids in det_ids.items():
            behind = dict(zip(track_ids[frame], track_dets[frame], strict=True))
            for det, track in zip(ids, det_tracks[frame], strict=True):
                if track >= 0:      # the track's box in this frame is that very detection
                    assert behind[track] == det
                    tracked += 1
        total = sum(len(v) for v in det_ids.values())
        assert 0.3 * total < tracked < total        # some tracked, some not: not all -1
        # Occlusion and truncation are unknown for detections: not logged as -1 any more.
        assert not column(rrd, "/world/ego/detections", "occlusion")
        gt_of_track = column(rrd, "/world/ego/tracks", "gt_id")
        assert any(g >= 0 for _, cell in gt_of_track for g in cell)


def test_numbers_are_rounded_for_display(sample_rrd):
    for name in ("score", "theta_det", "reduced_cost", "iou_gt", "distance_m"):
        values = np.concatenate([np.asarray(v, np.float64) for _, v in
                                 column(sample_rrd, "/world/ego/detections", name)])
        finite = values[np.isfinite(values)]
        assert len(finite) and np.allclose(finite, np.round(finite, 3), atol=1e-12), name


# ---------------------------------------------------------------------------- colours (defect 3)
def test_gt_has_one_colour_that_is_not_near_white_and_the_legend_names_every_colour(sample_rrd):
    colours = {c for _, cell in column(sample_rrd, "/world/ego/gt", "Boxes3D:colors")
               for c in cell}
    assert colours == {int(pack_rgba(np.array([GT_COLOUR], np.uint8))[0])}
    assert min(GT_COLOUR) < 200
    text = column(sample_rrd, "/legend", "TextDocument:text", static=True)[0][1][0]
    assert all(name in text for name in legend())
    assert column(sample_rrd, "/legend/swatches", "EncodedImage:blob", static=True)
    # Error kinds in their own colours, IDS and FRAG apart; series coloured the same.
    lines = column(sample_rrd, "/metrics/count", "SeriesLines:names", static=True)[0][1]
    assert lines[:len(ERROR_CODES)] == list(ERROR_CODES)


def test_headline_metrics_are_in_the_summary(kitti_rrd, kitti_run):
    run, ex = kitti_run
    summary = column(kitti_rrd, "/summary", "TextDocument:text", static=True)[0][1][0]
    t = run.evaluation.total
    assert f"**{100 * t.mota:.2f} %**" in summary and f"| {t.frag} | {t.fp} | {t.fn} |" in summary
    for code, n in ex.counts("error").items():
        assert f"| {code} | {n} |" in summary


# ----------------------------------------------------------------------- navigation (defect 4)
def test_the_layout_opens_on_the_frame_timeline_with_the_time_panel_expanded(kitti_rrd):
    """rerun 0.47's TimePanel has no play state (0.41's ``play_state="paused"`` is gone): a
    file opens playing; the review links land paused through the catalog
    (tests/workbench/annotate/test_review_viewer.py)."""
    import rerun.blueprint as rrb

    reader = RrdReader(kitti_rrd)
    store = reader.store(store=reader.blueprints()[0])
    values = {}
    for chunk in store.stream():
        if chunk.entity_path == "/time_panel":
            batch = chunk.to_record_batch()
            values.update({name: batch.column(name).to_pylist()[0]
                           for name in batch.column_names if name.startswith("TimePanel")})
    expanded = rrb.components.PanelStateBatch(["expanded"]).as_arrow_array().to_pylist()
    assert values["TimePanelBlueprint:state"] == expanded
    assert values["TimePanelBlueprint:timeline"] == ["frame"]
    assert "TimePanelBlueprint:play_state" not in values


# -------------------------------------------------------------------------- links (defect 4)
def test_the_link_layer_shows_chosen_links_and_only_the_links_that_matter_on_top(kitti_rrd):
    chosen = np.concatenate([np.asarray(v) for _, v in
                             column(kitti_rrd, "/world/ego/links", "lp_value")])
    assert len(chosen) > 100 and np.all(chosen == 1)
    candidates = np.concatenate([np.asarray(v) for _, v in
                                 column(kitti_rrd, "/world/ego/links/candidates", "lp_value")])
    assert len(candidates) > len(chosen) and set(np.unique(candidates)) == {0.0, 1.0}
    for (_, kinds), (_, dst), (_, src_gt), (_, dst_gt) in zip(
            column(kitti_rrd, "/world/ego/links/errors", "kind"),
            column(kitti_rrd, "/world/ego/links/errors", "dst_det"),
            column(kitti_rrd, "/world/ego/links/errors", "src_gt_id"),
            column(kitti_rrd, "/world/ego/links/errors", "dst_gt_id"), strict=True):
        needed = [d for k, d in zip(kinds, dst, strict=True) if k == "needed"]
        assert len(needed) == len(set(needed))           # at most one per detection
        for k, a, b in zip(kinds, src_gt, dst_gt, strict=True):
            assert (a != b) if k == "wrong" else (a == b >= 0)
    # The full candidate set is hidden by default in the layout.
    reader = RrdReader(kitti_rrd)
    blueprint = reader.store(store=reader.blueprints()[0])
    visible = [c.to_record_batch().column("EntityBehavior:visible").to_pylist()
               for c in blueprint.stream()
               if "/overrides/world/ego/links/candidates" in c.entity_path
               and "EntityBehavior:visible" in c.to_record_batch().column_names]
    assert visible == [[[False]], [[False]]]              # in both 3D views


# ----------------------------------------------------------------------------- charts (defect 5)
def test_lp_per_window_only_with_several_windows_and_frag_histograms(kitti_rrd, kitti_run,
                                                                       kitti_root, tmp_path):
    paths = set(entity_paths(kitti_rrd))
    assert "/lp/window/objective" not in paths            # one whole-sequence window
    frames, objective = scalar_series(kitti_rrd, "/lp/objective")
    assert frames == list(KITTI_FRAMES) and np.isfinite(objective).all()
    assert {"/errors/hist/frag_by_distance", "/errors/rate/frag_by_distance"} <= paths
    counts = column(kitti_rrd, "/errors/hist/frag_by_distance", "BarChart:values", static=True)
    widths = column(kitti_rrd, "/errors/hist/frag_by_distance", "BarChart:widths", static=True)
    assert sum(counts[0][1][0]["buffer"]) == kitti_run[1].counts("error")["FRAG"]  # whole seq
    assert np.all(np.asarray(widths[0][1]) > 1.0)          # bars as wide as their bins
    rrd = tmp_path / "windows.rrd"
    assert main(["--data", str(kitti_root), "--seq", "0020", "--frames", "0:40", "--window",
                 "20", "--overlap", "5", "--save", str(rrd)]) == 0
    assert len(scalar_series(rrd, "/lp/window/objective")[0]) >= 2


# ------------------------------------------------------------------------------ size (defect 6)
def test_the_sample_stays_under_0_8_mb_per_frame_with_compressed_images(sample_rrd):
    per_frame = sample_rrd.stat().st_size / len(SAMPLE_FRAMES)
    assert per_frame <= 0.8e6, f"{per_frame / 1e6:.2f} MB per frame"
    for entity in ("/bev/scene", "/features/bev_pair", "/features/crop_dst",
                   "/world/ego/camera/image"):
        assert not column(sample_rrd, entity, "Image:buffer"), f"{entity} is raw"
        media = {m for _, cell in column(sample_rrd, entity, "EncodedImage:media_type")
                 for m in cell}
        assert media and media <= {"image/png", "image/jpeg"}, entity
    points = [len(p) for _, p in column(sample_rrd, "/world/ego/lidar", "Points3D:positions")]
    assert len(points) == len(SAMPLE_FRAMES) and max(points) == 40_000


def test_thin_entities_come_in_few_chunks(sample_rrd):
    chunks: dict[str, int] = {}
    for chunk in RrdReader(sample_rrd).store().stream():
        chunks[chunk.entity_path] = chunks.get(chunk.entity_path, 0) + 1
    for entity in ("/world/ego/tracks", "/metrics/count", "/world/ego/links"):
        assert chunks[entity] <= 3, (entity, chunks[entity])


# -------------------------------------------------------------------- the rest of the replay
def test_detections_only_replay_logs_boxes_links_lp_and_errors(kitti_rrd):
    paths = set(entity_paths(kitti_rrd))
    for path in ("/world/ego/gt", "/world/ego/detections", "/world/ego/tracks",
                 "/world/ego/links", "/world/ego/lp/new", "/world/ego/errors", "/errors/log",
                 "/metrics/mota", "/bev/scene", "/world/ego/camera/tracks_wireframe",
                 "/errors/hist/fn_by_occlusion", "/summary", "/legend"):
        assert path in paths, path
    assert "/world/ego/lidar" not in paths and "/world/ego/camera/image" not in paths
    for entity in ("/world/ego/tracks", "/world/ego/detections", "/world/ego/links",
                   "/world/ego/gt", "/bev/scene"):
        counts = rows_per_frame(kitti_rrd, entity)
        assert sorted(counts) == list(KITTI_FRAMES) and set(counts.values()) == {1}, entity
    # Tracks are nearly all on a GT box; detections less so (false positives, loose boxes).
    for entity, name, share in (("/world/ego/tracks", "iou_gt", 0.9),
                                ("/world/ego/detections", "iou_gt", 0.6)):
        ious = np.concatenate([v for _, v in column(kitti_rrd, entity, name)])
        ious = ious[np.isfinite(ious)]
        assert ious.min() >= 0.0 and ious.max() <= 1.0 and (ious >= 0.5).mean() > share, entity


def test_running_metrics_match_the_devkit_on_truncated_sequences(kitti_rrd, kitti_run):
    from tracker.metrics import EvalConfig, evaluate

    run, _ = kitti_run
    frames, mota = scalar_series(kitti_rrd, "/metrics/mota")
    assert frames == list(KITTI_FRAMES)
    # The running MOTA at frame t is the devkit's MOTA of frames 0..t, computed here
    # independently by evaluating the truncated sequence.
    seq, tracks = run.sequence, run.tracks
    for t in (29, 59):
        upto = {"0020": seq.gt[seq.gt.frame <= t]}
        ev = evaluate(upto, {"0020": tracks[tracks.frame <= t]}, {"0020": t + 1}, EvalConfig())
        assert mota[frames.index(t)] == pytest.approx(ev.total.mota, abs=1e-12), t
    counts = column(kitti_rrd, "/metrics/count", "Scalars:scalars")
    assert len(counts) == len(KITTI_FRAMES) and all(len(v) == len(ERROR_CODES) + 1
                                                    for _, v in counts)


def test_recording_holds_the_blueprint_and_versions(kitti_rrd):
    import rerun as rr

    assert len(RrdReader(kitti_rrd).blueprints()) >= 1
    version = column(kitti_rrd, "/info", "rerun_sdk_version", static=True)
    assert version[0][1] == [rr.__version__]


# ----------------------------------------------------------------------- simulated sensors
@pytest.fixture(scope="module")
def sim_rrd(tmp_path_factory, world_root) -> Path:
    """The small test world (LIDAR, images, oxts), all 30 frames, every LIDAR point, LIDAR
    coloured by box."""
    rrd = tmp_path_factory.mktemp("replay") / "sim.rrd"
    assert main(["--data", str(world_root), "--seq", "0000", "--save", str(rrd),
                 "--colour-points", "box", "--full-density"]) == 0
    return rrd


def test_sensor_replay_logs_one_row_per_frame_of_points_image_and_pose(sim_rrd, world_root):
    from tests.workbench.conftest import FRAMES
    from tracker.kitti import load_velodyne

    for entity in ("/world/ego/lidar", "/world/ego/camera/image", "/world/ego",
                   "/world/ego/tracks", "/world/ego/links", "/bev/scene"):
        counts = rows_per_frame(sim_rrd, entity)
        assert sorted(counts) == list(range(FRAMES)) and set(counts.values()) == {1}, entity
    positions = column(sim_rrd, "/world/ego/lidar", "Points3D:positions")
    scan = load_velodyne(world_root / "training/velodyne/0000/000007.bin")
    assert len(positions[7][1]) == len(scan)            # --full-density: every point
    assert np.allclose(np.array(positions[7][1]), scan[:, :3])


def test_match_net_inputs_are_logged_with_their_shapes(sim_rrd):
    paths = set(entity_paths(sim_rrd))
    assert {"/features/bev_pair", "/features/frontal_pair", "/features/crop_src",
            "/features/crop_dst", "/features/link"} <= paths
    for entity, shape in (("/features/bev_pair", (180, 200)),
                          ("/features/frontal_pair", (37, 124)),
                          ("/features/crop_dst", (224, 224))):
        blob = column(sim_rrd, entity, "EncodedImage:blob")[0][1][0]
        image = cv2.imdecode(np.asarray(blob, np.uint8), cv2.IMREAD_COLOR)
        assert image.shape[:2] == shape, entity


def test_projected_gt_wireframes_lie_inside_the_image_where_the_box_is_in_view(sim_rrd,
                                                                              world_root):
    from tracker.kitti import load_tracking_file

    labels = load_tracking_file(world_root / "training/label_02/0000.txt")
    strips = column(sim_rrd, "/world/ego/camera/gt_wireframe", "LineStrips2D:strips")
    checked = 0
    for frame, cell in strips:
        gt = labels[(labels.frame == frame) & ~labels.is_dontcare]
        if cell is None or len(gt) == 0 or (gt.truncation > 0.0).any():
            continue     # only frames whose every object is fully inside the image
        points = np.concatenate([np.array(s) for s in cell])
        assert points[:, 0].min() >= -1 and points[:, 0].max() <= 1242 + 1
        assert points[:, 1].min() >= -1 and points[:, 1].max() <= 375 + 1
        checked += 1
    assert checked > 0


def test_downsampling_caps_the_points(world_root, tmp_path):
    rrd = tmp_path / "small.rrd"
    assert main(["--data", str(world_root), "--seq", "0001", "--frames", "0:5",
                 "--max-points", "5000", "--save", str(rrd)]) == 0
    positions = column(rrd, "/world/ego/lidar", "Points3D:positions")
    assert [len(p) for _, p in positions] == [5000] * 5


def test_replaying_saved_results_shows_them_and_scores_them(kitti_root, tmp_path):
    """Ground truth written as results: every frame's tracks are the labels, MOTA stays 1."""
    from tracker.kitti import load_tracking_file, write_results

    labels = load_tracking_file(kitti_root / "training/label_02/0005.txt")
    cars = labels[labels.cls == "Car"]
    write_results(tmp_path / "results" / "0005.txt", cars.replace(score=np.ones(len(cars))))
    rrd = tmp_path / "results.rrd"
    assert main(["--data", str(kitti_root), "--seq", "0005", "--frames", "0:40",
                 "--results", str(tmp_path / "results"), "--save", str(rrd)]) == 0
    ids = column(rrd, "/world/ego/tracks", "track_id")
    for frame, cell in ids:
        assert sorted(cell) == sorted(cars.track_id[cars.frame == frame].tolist())
    _, mota = scalar_series(rrd, "/metrics/mota")
    assert len(mota) == 40 and np.all(mota == 1.0)
    assert not rows_per_frame(rrd, "/world/ego/links")      # no tracker run, no LP to show


# ------------------------------------------------------------------------- the real browser
def ink_rows(png: bytes) -> int:
    """Pixel rows below a view's header that hold text (pixels far from the background)."""
    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE).astype(int)
    background = int(np.median(image))
    body = image[60:]                      # below the column header
    return int((np.abs(body - background) > 80).any(axis=1).sum())


@pytest.mark.slow
def test_the_web_viewer_shows_the_error_log_of_a_detections_only_recording(kitti_rrd, kitti_run,
                                                                           browser):
    """Rerun's own web viewer in headless Chromium: the error log view is not empty (it was,
    when a static notice on errors/log shadowed every error row). A recording served as a file
    plays: rerun 0.47's blueprint has no play state, and ``#when`` is ignored on a file (the
    review links land paused through the catalog instead: test_review_viewer.py)."""
    from tests.workbench.rerun_web import served_viewer

    with served_viewer(kitti_rrd, browser, last_frame=KITTI_FRAMES.stop - 1) as viewer:
        assert viewer.frame_range() == (KITTI_FRAMES.start, KITTI_FRAMES.stop - 1)
        views = viewer.views()
        log = views["errors (click a frame to go there)"]
        assert log["class"] == "TextLog" and log["origin"] == "/errors/log"
        assert views["ID switches"]["origin"] == "/errors/log"
        png = viewer.screenshot_view(log["id"])
        assert png[:4] == b"\x89PNG"
        rows = ink_rows(png)
        play_state = viewer.play_state()
    assert rows > 40, f"the error log view shows {rows} rows of text pixels"
    assert play_state in ("PLAY_STATE_PLAYING", "PLAY_STATE_FOLLOWING"), play_state


def test_error_boxes_carry_the_reports_blame_and_margin(kitti_rrd, kitti_run):
    """The replay shows the report's analysis (workbench.analysis, one source of truth): every
    error box carries the blame and margin the report writes to errors.csv for its event."""
    from workbench.analysis.pipeline import analyse_sequence

    run, _ = kitti_run
    table = analyse_sequence(run, run.evaluation.config, run.model, images=False).errors
    expected = dict(zip(table.event_id.tolist(), zip(table.blame.tolist(),
                                                     table.margin.tolist(), strict=True),
                        strict=True))
    events = [e for _, cell in column(kitti_rrd, "/world/ego/errors", "event_id") for e in cell]
    blames = [b for _, cell in column(kitti_rrd, "/world/ego/errors", "blame") for b in cell]
    margins = [m for _, cell in column(kitti_rrd, "/world/ego/errors", "margin") for m in cell]
    assert len(events) == len(blames) == len(margins) > 20
    assert {b for b in blames} - {""} and all(b == expected[e][0]
                                               for e, b in zip(events, blames, strict=True))
    for e, m in zip(events, margins, strict=True):
        want = expected[e][1]
        assert (np.isnan(want) and np.isnan(m)) or m == pytest.approx(want, abs=5e-4), e
    texts = [t for _, cell in column(kitti_rrd, "/errors/log", "TextLog:text") for t in cell]
    assert sum(" | blame " in t for t in texts) == sum(bool(b) for b in blames)


def test_histograms_use_the_reports_bins_and_counts(kitti_rrd, kitti_run):
    """The replay's bar charts are the report's tables: FP per distance bin and the link error
    rate per occlusion level equal workbench.analysis.histograms for the same run."""
    from workbench.analysis.histograms import condition_histograms
    from workbench.analysis.pipeline import analyse_sequence

    run, _ = kitti_run
    a = analyse_sequence(run, run.evaluation.config, run.model, blame=False, images=False)
    tables = {h.condition.name: h for h in condition_histograms(
        a.detections, a.link_dst, a.link_wrong, a.errors.conditions, a.errors.records.kind)}
    def bars(entity: str) -> np.ndarray:
        cell = column(kitti_rrd, entity, "BarChart:values", static=True)[0][1]
        return np.array(cell[0]["buffer"])

    assert np.array_equal(bars("/errors/hist/fp_by_distance"),
                          tables["distance_m"].errors["FP"][:-1])
    assert tables["distance_m"].errors["FP"].sum() > 0
    np.testing.assert_allclose(bars("/errors/hist/links_by_occlusion"),
                               np.nan_to_num(tables["occlusion"].link_error_rate[:-1]))


