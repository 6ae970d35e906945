"""Replay: real recordings written and read back with rerun's own API (what the viewer shows).

Three recordings, each made once per module: real KITTI 0020 detections-only (no images, LIDAR
or oxts; frames 0-59, which hold FRAG events), the rendered sample world (frames 0-29, full
LIDAR density on disk, the default density in the recording) and the small test world with
every LIDAR point. A real headless browser opens the detections-only one in rerun's own web
viewer.
"""

from __future__ import annotations

import os
import queue
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.parse
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import psutil
import pytest
from rerun.chunk import RrdReader

from tests.workbench.rrd import column, entity_paths, rows_per_frame, scalar_series
from workbench.analysis.events import ERROR_CODES
from workbench.analysis.explain import CAUSES
from workbench.replay.cli import main
from workbench.replay.rerun_log import GT_COLOUR, PALETTE, pack_rgba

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
        causes = [c for _, cell in column(rrd, "/world/ego/errors", "cause") for c in cell]
        assert causes and set(causes) <= set(CAUSES)
    levels = {lv for _, cell in column(kitti_rrd, "/errors/log", "TextLog:level") for lv in cell}
    assert {"MISS", "DROP", "FP", "FRAG"} <= levels


def test_dropped_detections_are_their_own_error_kind(sample_rrd, kitti_rrd):
    errors = column(sample_rrd, "/world/ego/errors", "error")
    kinds = {k for _, cell in errors for k in cell}
    assert {"MISS", "DROP"} <= kinds
    # Every DROP box names the detection that was dropped; that detection was left out by the
    # LP (lp_value 0) and belongs to no track. On both recordings: with the PointRCNN-like
    # detector the sample's first 30 frames have only a few drops.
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
    assert checked["sample"] >= 1 and sum(checked.values()) > 5, checked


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
    legend = column(sample_rrd, "/legend", "TextDocument:text", static=True)[0][1][0]
    assert all(name in legend for name in PALETTE)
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
def test_the_layout_opens_paused_with_the_time_panel_expanded(kitti_rrd):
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
    paused = rrb.components.PlayStateBatch(["paused"]).as_arrow_array().to_pylist()
    assert values["TimePanelBlueprint:state"] == expanded
    assert values["TimePanelBlueprint:play_state"] == paused
    assert values["TimePanelBlueprint:timeline"] == ["frame"]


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


def test_bad_input_is_a_clear_error(kitti_root, tmp_path, capsys):
    assert main(["--data", str(kitti_root), "--seq", "0000", "--frames", "50:10",
                 "--save", str(tmp_path / "x.rrd")]) == 2
    assert "--frames" in capsys.readouterr().err
    assert main(["--data", str(kitti_root), "--seq", "0042",
                 "--save", str(tmp_path / "y.rrd")]) == 2
    assert "sequence 0042 not found" in capsys.readouterr().err
    assert not (tmp_path / "x.rrd").exists() and not (tmp_path / "y.rrd").exists()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_serve_binds_grpc_to_localhost_and_shuts_down_cleanly(kitti_root, tmp_path):
    port = free_port()
    env = {k: v for k, v in os.environ.items() if k != "RERUN"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "workbench.replay", "--data", str(kitti_root), "--seq", "0000",
         "--frames", "0:5", "--save", str(tmp_path / "live.rrd"), "--serve", "--port", str(port),
         "--linger", "60"], cwd=REPO, env=env, stdout=subprocess.PIPE,
        stderr=(tmp_path / "stderr.txt").open("w"), text=True)
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(line) for line in proc.stdout],
                     daemon=True).start()
    out = []
    try:
        deadline = time.monotonic() + 60
        # The server's own word that logging is done and it serves until interrupted.
        while time.monotonic() < deadline and not any("Ctrl-C to stop" in o for o in out):
            try:
                out.append(lines.get(timeout=max(deadline - time.monotonic(), 0.01)))
            except queue.Empty:
                break
        assert any("Ctrl-C to stop" in o for o in out), out
        listening = [c for c in psutil.Process(proc.pid).net_connections("tcp")
                     if c.status == psutil.CONN_LISTEN and c.laddr.port == port]
        assert listening, "gRPC server is not listening"
        assert {c.laddr.ip for c in listening} == {"127.0.0.1"}
        with socket.create_connection(("127.0.0.1", port), timeout=5):
            pass
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, (tmp_path / "stderr.txt").read_text()
    assert any("serving gRPC on 127.0.0.1" in o for o in out)
    assert "/world/ego/tracks" in entity_paths(tmp_path / "live.rrd")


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
    when a static notice on errors/log shadowed every error row), and the recording opens
    paused."""
    from tests.workbench.rerun_web import served_viewer

    with served_viewer(kitti_rrd, browser, last_frame=KITTI_FRAMES.stop - 1) as viewer:
        assert viewer.frame_range() == (KITTI_FRAMES.start, KITTI_FRAMES.stop - 1)
        views = viewer.views()
        log = next(v for v in views.values() if v["origin"] == "/errors/log")
        assert log["class"] == "TextLog"
        png = viewer.screenshot_view(log["id"])
        assert png[:4] == b"\x89PNG"
        rows = ink_rows(png)
        start = viewer.current_time()
        time.sleep(1.0)
        assert viewer.current_time() == start        # paused: the cursor does not move
    assert rows > 40, f"the error log view shows {rows} rows of text pixels"
    # The 0.41 blueprint cannot place the cursor; the viewer opens at the first frame or (seen
    # with this recording) at the first error frame, never past it.
    errors = kitti_run[1].records.frame
    first_error = int(errors[errors >= KITTI_FRAMES.start].min())
    assert start is None or KITTI_FRAMES.start <= start <= first_error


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


def test_the_command_prints_the_headline_and_where_the_errors_are(world_root, tmp_path,
                                                                  capsys, monkeypatch):
    """The last lines a user reads: the recording's headline metrics (the same numbers as its
    summary panel), the error kinds and the first error frame, then where the file is and,
    with a display, the command that opens it."""
    monkeypatch.setenv("DISPLAY", ":0")
    rrd = tmp_path / "head.rrd"
    assert main(["--data", str(world_root), "--seq", "0000", "--save", str(rrd),
                 "--max-points", "500"]) == 0
    out = capsys.readouterr().out.splitlines()
    headline = next(line for line in out if line.startswith("0000 Car: MOTA "))
    summary = column(rrd, "/summary", "TextDocument:text", static=True)[0][1][0]
    mota = headline.split("MOTA ")[1].split(" %")[0]
    assert f"**MOTA {mota} %**" in summary
    first = summary.split("first error at frame ")[1].split(";")[0]
    assert f"first error at frame {first};" in headline
    assert out[-2].startswith(f"saved {rrd}") and out[-1] == f"open it with: rerun {rrd}"


def headline_of(capsys) -> str:
    return next(line for line in capsys.readouterr().out.splitlines() if " MOTA " in line)


def test_the_headline_is_the_frames_replayed(world_root, tmp_path, capsys):
    """``--frames A:B``: the headline counts the events of those frames (it reported the whole
    sequence). From frame 0 they are the devkit's metrics of the truncated sequence, evaluated
    here independently; further on, the events of the range (the error log's rows)."""
    from tracker.metrics import EvalConfig, evaluate
    from tracker.sequence import Sequence
    from workbench.analysis.run import prepare_run

    run = prepare_run(Sequence(world_root, "0000", world_root / "detections/sim/Car"), "Car")
    gt, tracks = run.sequence.gt, run.tracks
    base = ["--data", str(world_root), "--seq", "0000", "--max-points", "100"]
    assert main([*base, "--frames", "0:12", "--save", str(tmp_path / "a.rrd")]) == 0
    headline = headline_of(capsys)
    t = evaluate({"0000": gt[gt.frame < 12]}, {"0000": tracks[tracks.frame < 12]},
                 {"0000": 12}, EvalConfig()).total
    assert headline.startswith(f"0000 Car frames 0-11 of 0-29: MOTA {100 * t.mota:.2f} %, "
                               f"IDS {t.ids}, FRAG {t.frag}, FP {t.fp}, FN {t.fn} ("), headline
    whole = run.evaluation.total
    assert (t.fn, t.fp) != (whole.fn, whole.fp)       # the range, not the whole sequence
    assert main([*base, "--frames", "12:30", "--save", str(tmp_path / "b.rrd")]) == 0
    rest = headline_of(capsys)
    fn = int(rest.split("FN ")[1].split(" ")[0])
    assert rest.startswith("0000 Car frames 12-29 of 0-29: ") and fn == whole.fn - t.fn
    events = run.evaluation.records
    first = int(events.frame[(events.frame >= 12)
                             & np.isin(events.kind, ["FP", "FN", "IDS", "FRAG"])].min())
    assert f"first error at frame {first};" in rest


def test_undefined_metrics_read_n_a(world_root, tmp_path, capsys):
    """A sequence without a labelled object of the class: MOTA and MOTP are undefined, printed
    ``n/a`` as tracker.evaluate prints them, never ``MOTA -inf %`` (in the headline and the
    recording's summary). The test world's 0001 with its pedestrian labels taken out, tracked
    as Pedestrian (detections only: calibration, oxts, labels, detections)."""
    root = tmp_path / "data"
    for part in ("calib", "oxts", "label_02"):
        (root / "training" / part).mkdir(parents=True)
        text = (world_root / "training" / part / "0001.txt").read_text()
        if part == "label_02":
            text = "".join(line for line in text.splitlines(keepends=True)
                           if line.split(" ")[2] != "Pedestrian")
        (root / "training" / part / "0001.txt").write_text(text)
    dets = world_root / "detections" / "sim" / "Pedestrian"
    rrd = tmp_path / "p.rrd"
    assert main(["--data", str(root), "--dets", str(dets), "--seq", "0001", "--cls",
                 "pedestrian", "--save", str(rrd)]) == 0
    headline = headline_of(capsys)
    assert headline.startswith("0001 Pedestrian: MOTA n/a, ") and "inf" not in headline
    summary = column(rrd, "/summary", "TextDocument:text", static=True)[0][1][0]
    assert "**MOTA n/a** · MOTP n/a" in summary and "inf" not in summary


def test_without_a_display_the_replay_ends_with_the_serve_web_recipe(world_root, tmp_path,
                                                                    capsys, monkeypatch):
    """No DISPLAY and no WAYLAND_DISPLAY (a server, a container): ``rerun FILE`` fails there,
    so the last lines give the README's recipe (rerun's web viewer on 127.0.0.1, the page's
    address with the same ports). That the recipe serves is checked by the slow test below,
    that the page shows the recording by test_the_web_viewer_shows_... (the same recipe)."""
    from workbench.replay.cli import SERVE_WEB_PORT, SERVE_WEB_VIEWER_PORT

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    rrd = tmp_path / "with space" / "0000.rrd"
    assert main(["--data", str(world_root), "--seq", "0000", "--frames", "0:2",
                 "--max-points", "100", "--save", str(rrd)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert not any(line.startswith("open it with") for line in out)
    command = out[-2].split("serve it to a browser with: ")[1]
    assert shlex.split(command) == ["rerun", "--serve-web", "--bind", "127.0.0.1", "--port",
                                    str(SERVE_WEB_PORT), "--web-viewer-port",
                                    str(SERVE_WEB_VIEWER_PORT), str(rrd)]
    source = urllib.parse.quote(f"rerun+http://127.0.0.1:{SERVE_WEB_PORT}/proxy", safe="")
    assert out[-1].startswith(f"then open http://127.0.0.1:{SERVE_WEB_VIEWER_PORT}/?url={source} ")


@pytest.mark.slow
def test_the_printed_serve_web_recipe_serves_the_recording(world_root, tmp_path, capsys,
                                                          monkeypatch):
    """The printed command, run (with two free ports in place of the README's, which another
    process may hold on a shared machine): the web viewer's page answers at the printed
    address and rerun's gRPC server listens on the printed port, on 127.0.0.1 only."""
    from tests.workbench.rerun_web import rerun_binary

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    rrd = tmp_path / "0000.rrd"
    assert main(["--data", str(world_root), "--seq", "0000", "--frames", "0:2",
                 "--max-points", "100", "--save", str(rrd)]) == 0
    out = capsys.readouterr().out.splitlines()
    argv = shlex.split(out[-2].split("serve it to a browser with: ")[1])
    url = out[-1].split("then open ")[1].split(" ")[0]
    grpc, web = free_port(), free_port()
    swap = {argv[argv.index("--port") + 1]: str(grpc),
            argv[argv.index("--web-viewer-port") + 1]: str(web)}
    argv = [str(rerun_binary()), *(swap.get(a, a) for a in argv[1:])]
    for old, new in swap.items():
        url = url.replace(f"%3A{old}%2F", f"%3A{new}%2F").replace(f":{old}/", f":{new}/")
    server = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              env={**os.environ, "RUST_LOG": "error"})
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                page = urllib.request.urlopen(url, timeout=2).read()
                break
            except OSError:
                assert time.monotonic() < deadline and server.poll() is None
                time.sleep(0.2)
        assert b"<html" in page.lower() or b"<!doctype html" in page.lower()
        listening = {c.laddr.ip for c in psutil.Process(server.pid).net_connections("tcp")
                     if c.status == psutil.CONN_LISTEN and c.laddr.port == grpc}
        assert listening == {"127.0.0.1"}
    finally:
        server.terminate()
        server.wait(timeout=10)


# ------------------------------------------------------- a newcomer's mistakes (issue 19)
@pytest.fixture(scope="module")
def pedestrian_run(world_root, tmp_path_factory) -> Path:
    """python -m tracker.track --cls Pedestrian over the test world: a results folder whose
    manifest (config.json) says Pedestrian."""
    from tracker.cli.track import main as track_main

    out = tmp_path_factory.mktemp("pedestrian") / "results"
    assert track_main(["--data", str(world_root), "--dets",
                       str(world_root / "detections" / "sim" / "Pedestrian"), "--cls",
                       "Pedestrian", "--out", str(out)]) == 0
    return out


def one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("error: ")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_a_saved_runs_manifest_gives_the_class(world_root, pedestrian_run, tmp_path, capsys):
    """--results of a Pedestrian run without --cls: replayed and scored as Pedestrian (it was
    scored as Car: every car missed); a --cls that contradicts the run is refused naming both."""
    rrd = tmp_path / "ped.rrd"
    assert main(["--data", str(world_root), "--seq", "0001", "--results", str(pedestrian_run),
                 "--max-points", "100", "--save", str(rrd)]) == 0
    assert headline_of(capsys).startswith("0001 Pedestrian: MOTA ")
    assert main(["--data", str(world_root), "--seq", "0001", "--results", str(pedestrian_run),
                 "--cls", "car", "--save", str(tmp_path / "car.rrd")]) == 2
    line = one_error_line(capsys)
    assert "--cls Car contradicts" in line and "the run tracked Pedestrian" in line
    assert not (tmp_path / "car.rrd").exists()


def test_detections_of_another_class_are_one_clear_line_end_to_end(world_root, tmp_path):
    """Pedestrian detections with the default --cls Car, as a user runs it: it printed
    ``MOTA 0.00 %`` with every car missed (or ``-inf``) and exit 0; now exit 2 and one line
    naming the file, the classes it holds and the fix, and no recording."""
    dets = world_root / "detections" / "sim" / "Pedestrian"
    env = {k: v for k, v in os.environ.items() if k != "RERUN"}
    proc = subprocess.run([sys.executable, "-m", "workbench.replay", "--data", str(world_root),
                           "--seq", "0000", "--dets", str(dets), "--save",
                           str(tmp_path / "x.rrd")], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr[-2000:]
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error: ")]
    from tracker.kitti import load_detections

    held = len(load_detections(dets / "0000.txt"))
    assert errors == [f"error: --dets {dets / '0000.txt'}: no Car detection (the file holds "
                      f"Pedestrian {held}); pass --cls Pedestrian, or --dets with Car "
                      f"detections"], proc.stderr
    assert not (tmp_path / "x.rrd").exists()


@pytest.mark.parametrize("case", ["data typo", "data is training/", "dets missing",
                                  "results of another class, no manifest"])
def test_a_mistyped_or_mismatched_input_is_named(case, world_root, tmp_path, capsys):
    """Each mistake says what is wrong with the path the user gave (``--dets /nonexistent``
    named the data's detection folder; ``--data ../shared/kiti`` said 'available: none')."""
    args = {"--data": str(world_root), "--seq": "0000", "--save": str(tmp_path / "x.rrd")}
    if case == "data typo":
        args["--data"] = str(tmp_path / "kiti")
        expected = f"--data {tmp_path / 'kiti'}: no such folder"
    elif case == "data is training/":
        args["--data"] = str(world_root / "training")
        expected = f"pass {world_root}, the folder holding training/"
    elif case == "dets missing":
        args["--dets"] = "/nonexistent"
        expected = "--dets /nonexistent: no such folder"
    else:
        results = tmp_path / "results"
        results.mkdir()
        from tracker.kitti import load_tracking_file, write_results

        labels = load_tracking_file(world_root / "training" / "label_02" / "0000.txt")
        walkers = labels[labels.cls == "Pedestrian"]
        write_results(results / "0000.txt", walkers.replace(score=np.ones(len(walkers))))
        args["--results"] = str(results)
        expected = (f"--results {results / '0000.txt'}: no Car result (the file holds "
                    f"Pedestrian {len(walkers)}); pass --cls Pedestrian")
    assert main([str(a) for kv in args.items() for a in kv]) == 2
    assert expected in one_error_line(capsys)
    assert not (tmp_path / "x.rrd").exists()


# ------------------------------------------------------------------------- a full disk
def test_a_full_disk_is_said_and_the_previous_recording_is_kept(world_root, tmp_path,
                                                                capsys):
    """The recording's temporary file (``.SEQ.tmp-PID.rrd``, this process) is /dev/full, which
    fails every write with ENOSPC as a full disk does: exit 2, one line that says the disk is
    full, the previous recording at --save untouched, no temporary left. (It was an internal
    error, exit 1.)"""
    from tracker.outputs import temporary_path

    save = tmp_path / "0000.rrd"
    save.write_bytes(b"RRF2 the previous recording")
    temporary_path(save).symlink_to("/dev/full")
    assert main(["--data", str(world_root), "--seq", "0000", "--frames", "0:3",
                 "--max-points", "100", "--save", str(save)]) == 2
    line = one_error_line(capsys)
    assert f"--save {save}: the disk is full (No space left on device" in line, line
    assert save.read_bytes() == b"RRF2 the previous recording"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["0000.rrd"]


def _namespaces_work() -> bool:
    try:
        return subprocess.run(["unshare", "-rm", "true"], capture_output=True,
                              timeout=10).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


@pytest.mark.slow
@pytest.mark.skipif(not _namespaces_work(), reason="no user and mount namespaces (unshare -rm) "
                    "here, so no small file system to fill")
def test_a_disk_that_fills_up_mid_replay_keeps_what_was_written(world_root, tmp_path):
    """A real file system that fills up: a 3 MB tmpfs in a user and mount namespace (no root
    needed where unprivileged namespaces are allowed), the replay saving into it at full LIDAR
    density. rerun's file writer stops with ENOSPC part way; the replay says the disk is full
    (exit 2, one line), keeps what was written as 0000.partial.rrd, as Ctrl-C does (rerun's
    stream reader reads its chunks), and never writes --save: the previous recording there
    stays as it was."""
    mount = tmp_path / "small"
    mount.mkdir()
    save = mount / "0000.rrd"
    script = (f"mount -t tmpfs -o size=3m tmpfs {mount} && "
              f"printf 'RRF2 previous' > {save} && "
              f"{sys.executable} -m workbench.replay --data {world_root} --seq 0000 "
              f"--full-density --save {save} 2> {tmp_path / 'stderr.txt'}; echo rc=$?; "
              f"cat {save}; echo; echo listing: $(ls -A {mount}); "
              f"{sys.executable} -c \"from pathlib import Path; "
              f"p = Path('{mount / '0000.partial.rrd'}'); "
              f"print('partial', p.stat().st_size, p.read_bytes()[:4])\"; "
              f"echo chunks: $(rerun rrd print {mount / '0000.partial.rrd'} 2>/dev/null "
              f"| grep -c '^Chunk(')")
    env = {k: v for k, v in os.environ.items() if k != "RERUN"}
    proc = subprocess.run(["unshare", "-rm", "sh", "-c", script], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=300)
    err = (tmp_path / "stderr.txt").read_text()
    out = proc.stdout.splitlines()
    assert "rc=2" in out, (proc.stdout, proc.stderr, err[-3000:])
    errors = [line for line in err.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and "Traceback" not in err, err[-3000:]
    assert f"--save {save}: the disk is full (No space left on device" in errors[0]
    assert f"is kept in {mount / '0000.partial.rrd'}" in errors[0]
    assert "RRF2 previous" in out                            # --save untouched
    listing = next(line for line in out if line.startswith("listing: "))
    assert listing.split()[1:] == ["0000.partial.rrd", "0000.rrd"]
    partial = next(line for line in out if line.startswith("partial "))
    assert int(partial.split()[1]) > 100_000 and "b'RRF2'" in partial
    chunks = next(line for line in out if line.startswith("chunks: "))
    assert int(chunks.split()[1]) > 5, proc.stdout


def test_a_recording_cut_short_is_told_from_a_finished_one(kitti_rrd, tmp_path):
    """rerun reports a write failure during its last flush on stderr only; the replay then
    finds the file without rerun's footer and never renames it onto --save."""
    from workbench.replay.cli import is_complete_recording

    data = kitti_rrd.read_bytes()
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(data[: len(data) - 40])
    assert is_complete_recording(kitti_rrd) and not is_complete_recording(cut)
    assert not is_complete_recording(tmp_path / "absent.rrd")


def test_an_empty_detection_file_is_replayed_as_every_object_missed(world_root, tmp_path,
                                                                    capsys):
    """No detection at all in a sequence is no class mismatch (a detector may find nothing;
    a batch replays its sequences one by one): a note, then every object a MISS. It was an
    internal error (the margins of a window without detections)."""
    dets = tmp_path / "dets"
    dets.mkdir()
    (dets / "0001.txt").write_text("")
    assert main(["--data", str(world_root), "--seq", "0001", "--dets", str(dets),
                 "--frames", "0:5", "--max-points", "100",
                 "--save", str(tmp_path / "e.rrd")]) == 0
    out, err = capsys.readouterr()
    assert f"note: {dets / '0001.txt'} holds no detections: nothing to track" in err
    headline = next(line for line in out.splitlines() if " MOTA " in line)
    assert ", FP 0, " in headline and "(MISS " in headline and headline.endswith("frames none")
