"""Tracker: perfect tracks from perfect boxes, skip links, windows and stitching, bad input, CLI."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tracker.boxes import BoxesCam
from tracker.classes import TRACKED_CLASSES
from tracker.cli.track import main
from tracker.config import TrackerConfig
from tracker.costs import SpatialCostModel
from tracker.errors import DataError
from tracker.graph import GraphConfig
from tracker.model_io import load_model
from tracker.postprocess import PostprocessConfig as Post
from tracker.postprocess import postprocess_tracks
from tracker.tracking import Tracker, estimate_velocities
from tracker.windows import Assembly


def scene(n_frames: int = 30, n_objects: int = 4, seed: int = 0, score: float = 5.0) -> BoxesCam:
    """Cars on straight lines at 2-12 m/s, 4 m apart laterally, all detected every frame."""
    rng = np.random.default_rng(seed)
    start = np.column_stack([4.0 * np.arange(n_objects) - 6, np.full(n_objects, 1.6),
                             rng.uniform(15, 30, n_objects)])
    velocity = np.column_stack([np.zeros(n_objects), np.zeros(n_objects),
                                rng.uniform(0.2, 1.2, n_objects)])           # m per frame
    frames = np.repeat(np.arange(n_frames), n_objects)
    ids = np.tile(np.arange(n_objects), n_frames)
    xyz = start[ids] + velocity[ids] * frames[:, None] + rng.normal(0, 0.05, (len(ids), 3))
    box2d = np.column_stack([100 * ids, np.full(len(ids), 100.0), 100 * ids + 80,
                             np.full(len(ids), 180.0)])
    return BoxesCam.create(xyz_cam_m=xyz, hwl_m=np.tile([1.5, 1.6, 4.0], (len(ids), 1)),
                           rotation_y_rad=np.full(len(ids), np.pi / 2), frame=frames,
                           track_id=ids, cls_name=["Car"] * len(ids), box2d_px=box2d,
                           score=np.full(len(ids), score))


def assert_same_partition(truth: np.ndarray, found: np.ndarray) -> None:
    """Every true object maps to exactly one track and vice versa."""
    pairs = set(zip(truth.tolist(), found.tolist(), strict=True))
    assert len(pairs) == len(set(truth.tolist())) == len(set(found.tolist()))


def tracker(**changes) -> Tracker:
    return Tracker(SpatialCostModel(), replace(TrackerConfig(), **changes))


def match_rows(truth: BoxesCam, tracks: BoxesCam) -> np.ndarray:
    """Index of the track row at each truth row's frame and position."""
    key = {(int(f), round(float(x), 6)): i
           for i, (f, x) in enumerate(zip(tracks.frame, tracks.xyz_cam_m[:, 2], strict=True))}
    return np.array([key[(int(f), round(float(x), 6))]
                     for f, x in zip(truth.frame, truth.xyz_cam_m[:, 2], strict=True)])


@pytest.mark.parametrize("solver", ["lp", "mcf"])
def test_perfect_detections_give_perfect_tracks(solver):
    truth = scene()
    out = tracker(solver=solver).track_detections(truth.replace(track_id=np.full(len(truth), -1)),
                                                  num_frames=30)
    assert len(out.tracks) == len(truth)
    found = out.tracks.track_id[match_rows(truth, out.tracks)]
    assert_same_partition(truth.track_id, found)
    assert len(out.windows) == 1 and out.windows[0].first_pass is not None


def test_ground_truth_as_detections_scores_100_percent_mota(kitti_root):
    from tracker.metrics import EvalConfig, evaluate
    from tracker.sequence import Sequence

    seq = Sequence(kitti_root, "0000")
    gt = seq.gt
    cars = gt[gt.cls == "Car"]
    dets = cars.replace(track_id=np.full(len(cars), -1), score=np.full(len(cars), 5.0))
    out = tracker().track_detections(dets, seq.num_frames)
    ev = evaluate({"0000": gt}, {"0000": out.tracks}, {"0000": seq.num_frames},
                  EvalConfig(cls="car", mode="2d"))
    assert ev.total.ids == 0 and ev.total.fp == 0 and ev.total.fn == 0


def test_skip_links_bridge_a_dropped_detection():
    truth = scene(n_frames=20, n_objects=3)
    # Drop object 1 at frame 10: with consecutive links only its track splits in two.
    keep = ~((truth.track_id == 1) & (truth.frame == 10))
    dets = truth[keep].replace(track_id=np.full(int(keep.sum()), -1))
    split = tracker().track_detections(dets, 20)
    ids_split = split.tracks.track_id[match_rows(truth[keep], split.tracks)]
    assert len(set(ids_split[truth[keep].track_id == 1].tolist())) == 2

    bridged = tracker(graph=GraphConfig(max_gap=3), postprocess=Post(interpolate_max_gap=3)
                      ).track_detections(
        dets, 20)
    assert len(np.unique(bridged.tracks.track_id)) == 3
    # The gap is filled by an interpolated box between the neighbours.
    obj1 = bridged.tracks[bridged.tracks.track_id ==
                          bridged.tracks.track_id[match_rows(truth[truth.frame == 9][1:2],
                                                             bridged.tracks)][0]]
    assert 10 in obj1.frame.tolist() and len(obj1) == 20
    filled = obj1[obj1.frame == 10]
    neighbours = obj1[(obj1.frame == 9) | (obj1.frame == 11)]
    np.testing.assert_allclose(filled.xyz_cam_m[0], neighbours.xyz_cam_m.mean(axis=0))


@pytest.mark.parametrize("window,overlap", [(8, 3), (10, 4), (5, 1)])
def test_sliding_windows_stitch_ids_across_windows(window, overlap):
    truth = scene(n_frames=40, n_objects=4, seed=2)
    out = tracker(window=window, overlap=overlap).track_detections(
        truth.replace(track_id=np.full(len(truth), -1)), 40)
    assert len(out.windows) > 3
    assert len(out.tracks) == len(truth)
    assert_same_partition(truth.track_id, out.tracks.track_id[match_rows(truth, out.tracks)])
    # Output frame ranges tile the sequence exactly once.
    ranges = [w.output_frames for w in out.windows]
    assert ranges[0][0] == 0 and ranges[-1][1] == 40
    assert all(a[1] == b[0] for a, b in zip(ranges, ranges[1:], strict=False))
    for w in out.windows:
        assert w.graph.detections.frame.min() >= w.frames[0]
        assert w.graph.detections.frame.max() < w.frames[1]
        assert w.solution.reduced_cost.shape == (w.graph.n_variables,)


def test_windows_solved_in_any_order_then_assembled_give_the_same_tracks():
    """Each window is solved on its own (here last to first, by a fresh tracker each time);
    the assembly, in window order, gives the tracks of track_detections; out of order or
    unfinished it refuses."""
    dets = scene(n_frames=40, n_objects=4, seed=2).replace(track_id=np.full(160, -1))
    one = tracker(window=10, overlap=4)
    expected = one.track_detections(dets, 40).tracks
    plan = one.plan(dets, 40)
    assert len(plan.windows) > 3
    labels = {w: tracker(window=10, overlap=4).solve_window(plan, w).track_id
              for w in reversed(range(len(plan.windows)))}
    assembly = Assembly(plan, one.config)
    with pytest.raises(ValueError, match="in order"):
        assembly.add(1, labels[1])
    for w in range(len(plan.windows) - 1):
        assembly.add(w, labels[w])
    with pytest.raises(ValueError, match="windows added"):
        assembly.tracks()
    assembly.add(len(plan.windows) - 1, labels[len(plan.windows) - 1])
    tracks = assembly.tracks()
    for name in ("frame", "track_id", "xyz_cam_m", "hwl_m", "score"):
        np.testing.assert_array_equal(getattr(tracks, name), getattr(expected, name))


def test_window_record_keeps_what_the_replay_shows():
    out = tracker().track_detections(scene(n_frames=10).replace(
        track_id=np.full(40, -1)), 10)
    w = out.windows[0]
    assert w.link_features is not None and len(w.link_features.gap) == w.graph.n_link
    assert len(w.costs.theta_link) == w.graph.n_link
    assert w.velocity_mpf.shape == (w.graph.n_det, 3)
    np.testing.assert_array_equal(out.detections.frame[w.detection_index],
                                  w.graph.detections.frame)
    # Velocities of the straight-line cars are recovered (+z, 0.2-1.2 m / frame).
    assert np.nanmin(w.velocity_mpf[:, 2]) > 0.1 and np.nanmax(np.abs(w.velocity_mpf[:, 0])) < 0.2


@pytest.mark.parametrize("solver", ["lp", "mcf"])
def test_skipping_reduced_costs_changes_no_track(solver):
    dets = scene(n_frames=12, seed=3).replace(track_id=np.full(48, -1))
    config = replace(TrackerConfig(), solver=solver)
    full = Tracker(SpatialCostModel(), config).track_detections(dets, 12)
    fast = Tracker(SpatialCostModel(), config, reduced_costs=False).track_detections(dets, 12)
    for name in ("frame", "track_id", "xyz_cam_m", "score"):
        np.testing.assert_array_equal(getattr(fast.tracks, name), getattr(full.tracks, name))
    np.testing.assert_array_equal(fast.windows[0].solution.y, full.windows[0].solution.y)
    assert not np.isnan(full.windows[0].solution.reduced_cost).any()
    assert np.isnan(fast.windows[0].solution.reduced_cost).all() == (solver == "mcf")


def test_low_scores_and_isolated_false_positives_are_dropped():
    truth = scene(n_frames=15, n_objects=2)
    ghost = BoxesCam.create(xyz_cam_m=[[30.0, 1.6, 40.0]], hwl_m=[[1.5, 1.6, 4.0]],
                            rotation_y_rad=[0.0], frame=[7], cls_name=["Car"], score=[-3.0])
    dets = BoxesCam.concatenate([truth, ghost]).replace(track_id=np.full(len(truth) + 1, -1))
    model = SpatialCostModel(det_weights=(1.0, 0, 0, 0, 0), det_bias=0.0, new_end_cost=1.0)
    out = Tracker(model).track_detections(dets, 15)
    assert len(out.tracks) == len(truth)
    assert not ((out.tracks.frame == 7) & (out.tracks.xyz_cam_m[:, 2] == 40.0)).any()


def test_empty_inputs_give_empty_results():
    t = tracker(window=5, overlap=2)
    out = t.track_detections(BoxesCam.empty(), 12)
    assert len(out.tracks) == 0 and len(out.windows) >= 1
    assert len(t.track_detections(BoxesCam.empty(), 0).tracks) == 0
    # Detections in a few frames only, many empty frames in between and windows with nothing.
    sparse = scene(n_frames=30, n_objects=1)
    sparse = sparse[(sparse.frame < 3) | (sparse.frame > 26)]
    assert len(t.track_detections(sparse.replace(track_id=np.full(len(sparse), -1)),
                                  30).tracks) == len(sparse)
    # Detections too weak to select: nothing is output.
    weak = scene(n_frames=5).replace(score=np.full(20, -20.0))
    assert len(t.track_detections(weak, 5).tracks) == 0
    # Another class only: nothing to track.
    cyclists = scene(n_frames=5).replace(cls=np.full(20, "Cyclist", dtype="<U16"))
    assert len(t.track_detections(cyclists, 5).tracks) == 0


def test_nan_scores_and_out_of_range_frames_raise_data_error():
    dets = scene(n_frames=5)
    nan = BoxesCam(**{**dets.__dict__, "score": np.where(dets.frame == 2, np.nan, 1.0)})
    with pytest.raises(DataError, match="score"):
        tracker().track_detections(nan, 5)
    with pytest.raises(DataError, match="outside"):
        tracker().track_detections(dets, 3)


def test_trackers_do_not_share_ids_or_state():
    dets = scene(n_frames=10).replace(track_id=np.full(40, -1))
    a, b = tracker(), tracker()
    first = a.track_detections(dets, 10).tracks.track_id
    b.track_detections(dets, 10)
    np.testing.assert_array_equal(a.track_detections(dets, 10).tracks.track_id, first)
    assert set(first.tolist()) == {0, 1, 2, 3}


def test_velocity_estimate_of_a_track():
    truth = scene(n_frames=6, n_objects=1)
    labels = np.zeros(6, np.int64)
    labels[3] = -1                                         # one unselected detection
    v = estimate_velocities(truth, labels, span=1)
    assert np.isnan(v[3]).all() and np.isfinite(np.delete(v, 3, axis=0)).all()
    lone = estimate_velocities(truth, np.array([0, -1, -1, -1, -1, 1]))
    assert np.isnan(lone).all()


def test_postprocess_drops_short_tracks_and_fills_short_gaps_only():
    truth = scene(n_frames=10, n_objects=2)
    holes = truth[~np.isin(truth.frame, [3, 4, 5]) | (truth.track_id == 1)]
    holes = holes[~((holes.track_id == 1) & (holes.frame == 6))]
    out = postprocess_tracks(holes, Post(min_track_length=1, interpolate_max_gap=3))
    assert (out.track_id == 1).sum() == 10                # 1-frame gap (6) filled
    assert (out.track_id == 0).sum() == 7                 # 3-frame hole (gap 4) is not
    short = postprocess_tracks(holes[(holes.track_id == 0) | (holes.frame < 2)],
                               Post(min_track_length=3))
    assert set(short.track_id.tolist()) == {0}


def test_model_file_round_trip(tmp_path):
    from tracker.model_io import save_model

    model = SpatialCostModel(det_offset=-0.7, link_weights=tuple(np.arange(10.0)))
    config = TrackerConfig(graph=GraphConfig(max_gap=3), postprocess=Post(min_track_length=2))
    save_model(tmp_path / "m.json", model, config)
    loaded, loaded_config = load_model(tmp_path / "m.json")
    assert loaded == model and loaded_config == config
    (tmp_path / "bad.json").write_text("{\"cost_model\": {\"link_weights\": [1, 2]}}")
    with pytest.raises(DataError, match="bad.json"):
        load_model(tmp_path / "bad.json")


@pytest.mark.parametrize("cls", sorted(TRACKED_CLASSES))
def test_shipped_models_load(cls):
    model, config = load_model(TRACKED_CLASSES[cls].spatial_model_path)
    assert isinstance(model, SpatialCostModel) and config is not None
    assert config.cls.lower() == cls


def test_cli_writes_results_and_config(kitti_root, tmp_path, capsys):
    dets = kitti_root / "detections" / "pointrcnn" / "Car"
    code = main(["--data", str(kitti_root), "--dets", str(dets), "--out", str(tmp_path),
                 "--seqs", "0017,0003", "--solver", "lp", "--window", "40", "--overlap", "10"])
    assert code == 0
    assert (tmp_path / "0017.txt").is_file() and (tmp_path / "0003.txt").is_file()
    config = json.loads((tmp_path / "config.json").read_text())
    assert config["tracker"]["solver"] == "lp" and config["tracker"]["window"] == 40
    assert str(tmp_path) in capsys.readouterr().out
    lines = (tmp_path / "0003.txt").read_text().splitlines()
    assert lines and all(len(line.split(" ")) == 18 for line in lines)
    # The min-cost flow writes the very same tracks as the LP.
    assert main(["--data", str(kitti_root), "--dets", str(dets), "--out", str(tmp_path / "mcf"),
                 "--seqs", "0003", "--solver", "mcf", "--window", "40", "--overlap", "10"]) == 0
    assert (tmp_path / "mcf" / "0003.txt").read_text() == (tmp_path / "0003.txt").read_text()


def test_cli_bad_input_exits_2(kitti_root, tmp_path, capsys):
    assert main(["--data", str(kitti_root), "--dets", str(tmp_path / "nowhere"),
                 "--out", str(tmp_path / "out")]) == 2
    assert "nowhere: no such folder" in capsys.readouterr().err
    (tmp_path / "dets").mkdir()
    (tmp_path / "dets" / "0000.txt").write_text("0,2,1,2,3,4,nan,1,1,1,0,0,10,0,0\n")
    assert main(["--data", str(kitti_root), "--dets", str(tmp_path / "dets"),
                 "--out", str(tmp_path / "out")]) == 2
    assert "score" in capsys.readouterr().err
    # An empty detection file is a sequence without detections: an empty result file (and a
    # note), when the run has detections elsewhere; a run without any is refused.
    (tmp_path / "dets" / "0000.txt").write_text("")
    assert main(["--data", str(kitti_root), "--dets", str(tmp_path / "dets"),
                 "--out", str(tmp_path / "out")]) == 2
    assert (f"--dets {tmp_path / 'dets' / '0000.txt'}: no detections at all, so nothing of "
            "class Car") in capsys.readouterr().err
    shutil.copy(kitti_root / "detections" / "pointrcnn" / "Car" / "0002.txt", tmp_path / "dets")
    assert main(["--data", str(kitti_root), "--dets", str(tmp_path / "dets"),
                 "--out", str(tmp_path / "out")]) == 0
    assert "note: sequence 0000: no Car detections (empty file)" in capsys.readouterr().err
    assert (tmp_path / "out" / "0000.txt").read_text() == ""


def test_ego_motion_poses_make_parked_cars_static():
    # The camera drives 1.5 m / frame forward past three parked cars, 4 m apart along z.
    n_frames, z_world = 12, np.array([30.0, 34.0, 38.0])
    frames = np.repeat(np.arange(n_frames), 3)
    z_cam = np.tile(z_world, n_frames) - 1.5 * frames
    x_cam = np.tile([-3.0, -3.0, -3.0], n_frames)
    dets = BoxesCam.create(xyz_cam_m=np.column_stack([x_cam, np.full(len(frames), 1.6), z_cam]),
                           hwl_m=np.tile([1.5, 1.6, 3.9], (len(frames), 1)),
                           rotation_y_rad=np.full(len(frames), np.pi / 2), frame=frames,
                           cls_name=["Car"] * len(frames), score=np.full(len(frames), 5.0))
    poses = np.tile(np.eye(4), (n_frames, 1, 1))
    poses[:, 2, 3] = 1.5 * np.arange(n_frames)
    out = tracker().track_detections(dets, n_frames, T_world_from_cam=poses)
    assert len(out.tracks) == len(dets) and len(np.unique(out.tracks.track_id)) == 3
    w = out.windows[0]
    # Velocities are estimated in the first frame's camera frame: parked cars do not move.
    np.testing.assert_allclose(w.velocity_mpf, 0.0, atol=1e-9)
    np.testing.assert_allclose(w.link_features.residual_m[w.solution.y[w.graph.link_slice] == 1],
                               0.0, atol=1e-9)
    # Output boxes stay in each frame's own camera frame.
    np.testing.assert_allclose(np.sort(out.tracks.xyz_cam_m[:, 2]), np.sort(z_cam))
    assert w.first_pass_graph is not None
    assert len(w.first_pass.y) == w.first_pass_graph.n_variables


def test_track_starts_extend_backwards_at_the_track_velocity():
    truth = scene(n_frames=12, n_objects=2)
    late = truth[(truth.frame >= 3) | (truth.track_id == 0)]      # object 1 starts at frame 3
    late = late[(late.frame >= 0)]
    out = postprocess_tracks(late, Post(extend_start_frames=2), num_frames=12)
    obj1 = out[out.track_id == 1]
    assert obj1.frame.min() == 1 and len(obj1) == 11
    # Frames 1, 2 continue the motion of frames 3..5 backwards (the cars move along z).
    v = (late[(late.track_id == 1) & (late.frame == 5)].xyz_cam_m -
         late[(late.track_id == 1) & (late.frame == 3)].xyz_cam_m) / 2
    first = late[(late.track_id == 1) & (late.frame == 3)].xyz_cam_m
    np.testing.assert_allclose(obj1[obj1.frame == 1].xyz_cam_m, first - 2 * v)
    # Object 0 already starts at frame 0: nothing before it; short tracks are left alone.
    assert (out.track_id == 0).sum() == 12
    short = postprocess_tracks(late[late.frame >= 9], Post(extend_start_frames=2), num_frames=12)
    assert len(short) == len(late[late.frame >= 9])
    with pytest.raises(ValueError, match="num_frames"):
        postprocess_tracks(late, Post(extend_start_frames=1))


def test_a_start_extended_from_a_shrinking_box_is_never_inside_out():
    """A car entering at the right border: its image box grows by 60 px a frame, so two frames
    back a straight line would give x1 > x2 (a box no evaluation can match). The extension
    keeps a 1 px box at the extrapolated centre; the 3D box still follows the line."""
    truth = scene(n_frames=8, n_objects=1)
    track = truth[truth.frame >= 3]
    boxes = track.box2d_px.copy()
    order = np.argsort(track.frame)
    for i, row in enumerate(order):            # x1 from 1180 down by 60 px a frame; x2 1241
        boxes[row] = [1180.0 - 60.0 * i, 150.0, 1241.0, 200.0]
    out = postprocess_tracks(track.replace(box2d_px=boxes), Post(extend_start_frames=2),
                             num_frames=8)
    extended = out.box2d_px[out.frame < 3]
    assert len(extended) == 2
    assert (extended[:, 2] - extended[:, 0] >= 1.0).all()
    assert (extended[:, 3] - extended[:, 1] >= 1.0).all()
    at1 = extended[out.frame[out.frame < 3] == 1][0]
    # A straight line: x1 1300 and x2 1241 at frame 1; the box kept is 1 px around 1270.5.
    np.testing.assert_allclose(at1, [1270.0, 150.0, 1271.0, 200.0])


def test_smoothing_fits_a_line_per_track_within_k_frames():
    truth = scene(n_frames=12, n_objects=2)
    rng = np.random.default_rng(3)
    jitter = rng.normal(0.0, 2.0, (len(truth), 4))
    noisy = truth.replace(box2d_px=truth.box2d_px + jitter,
                          xyz_cam_m=truth.xyz_cam_m + np.c_[jitter[:, :1] / 20, 0 * jitter[:, :2]])
    out = postprocess_tracks(noisy, Post(smooth_frames=2))
    assert np.array_equal(out.frame, noisy.frame) and np.array_equal(out.track_id, noisy.track_id)
    # The scene moves linearly: a local line brings the boxes closer to the truth ...
    before = np.abs(noisy.box2d_px - truth.box2d_px).mean()
    after = np.abs(out.box2d_px - truth.box2d_px).mean()
    assert after < 0.8 * before
    assert np.abs(out.xyz_cam_m[:, 0] - truth.xyz_cam_m[:, 0]).mean() \
        < 0.8 * np.abs(noisy.xyz_cam_m[:, 0] - truth.xyz_cam_m[:, 0]).mean()
    # ... and keeps an exact line as it is (nothing else changes).
    np.testing.assert_allclose(postprocess_tracks(truth, Post(smooth_frames=1)).box2d_px,
                               truth.box2d_px, atol=1e-9)
    np.testing.assert_array_equal(out.score, noisy.score)
    # Sizes: each track's median, per dimension (a car keeps its size); no smoothing, no change.
    sized = noisy.replace(hwl_m=noisy.hwl_m * rng.uniform(0.8, 1.2, noisy.hwl_m.shape))
    for tid in (0, 1):
        rows = sized.track_id == tid
        got = postprocess_tracks(sized, Post(smooth_frames=1))
        np.testing.assert_allclose(got.hwl_m[got.track_id == tid],
                                   np.broadcast_to(np.median(sized.hwl_m[rows], 0),
                                                   (rows.sum(), 3)))
    np.testing.assert_array_equal(postprocess_tracks(sized, Post()).hwl_m, sized.hwl_m)
    # Each row is the mean of itself and its neighbours (k = 1, three equally spaced rows) of the
    # same track only; a row with fewer than three rows in reach is left alone.
    one = postprocess_tracks(noisy, Post(smooth_frames=1))
    obj0 = noisy[noisy.track_id == 0]
    np.testing.assert_allclose(one[one.track_id == 0].box2d_px[5], obj0.box2d_px[4:7].mean(0))
    np.testing.assert_array_equal(one[one.track_id == 0].box2d_px[0], obj0.box2d_px[0])
    apart = noisy[(noisy.track_id == 1) & np.isin(noisy.frame, [0, 2, 4])]
    np.testing.assert_array_equal(postprocess_tracks(apart, Post(smooth_frames=1)).box2d_px,
                                  apart.box2d_px)


def test_post_processing_settings_round_trip_and_have_one_off_value():
    config = TrackerConfig(min_score=-0.5, postprocess=Post(smooth_frames=2, extend_start_frames=1))
    data = config.to_dict()
    assert data["postprocess"] == {"min_track_length": 1, "interpolate_max_gap": 0,
                                   "min_track_score": None, "extend_start_frames": 1,
                                   "smooth_frames": 2}
    assert TrackerConfig.from_dict(json.loads(json.dumps(data))) == config
    raw = config.without_postprocessing()
    assert raw.postprocess == Post() and (raw.graph, raw.min_score) == (config.graph, -0.5)
    assert TrackerConfig().min_score is None and Post().min_track_score is None
    with pytest.raises(DataError, match="postprocess.smooth_frames"):
        Post(smooth_frames=-1)
    flat = {**TrackerConfig().to_dict(), "smooth_frames": 1}     # the old flat shape
    with pytest.raises(DataError, match="unknown setting.*smooth_frames"):
        TrackerConfig.from_dict(flat)
    with pytest.raises(DataError, match="min_score must be >= -10000"):
        TrackerConfig(min_score=-1e9)            # no second spelling of "off"


def test_min_score_none_keeps_every_detection_and_a_threshold_drops_the_weak():
    dets = scene(n_frames=10, n_objects=2, score=-50.0)
    dets = dets.replace(track_id=np.full(len(dets), -1))
    assert len(tracker(min_score=None).plan(dets, 10).detections) == len(dets)
    assert len(tracker(min_score=-49.0).plan(dets, 10).detections) == 0


def _turning_poses(num_frames: int) -> np.ndarray:
    """(F, 4, 4) a camera that drives forward and turns about its y axis, from a heading of
    0.4 rad (no frame is the world's; test poses)."""
    poses = np.tile(np.eye(4), (num_frames, 1, 1))
    for t in range(num_frames):
        a = 0.4 + 0.01 * t
        poses[t, :3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
        poses[t, :3, 3] = [0.3 * t, 0.0, 1.2 * t]
    return poses


def test_first_pass_velocities_are_those_the_final_pass_used(kitti_root):
    """Per input row (shuffled, with rows of another class), the velocity of the window that
    outputs its frame, in the world frame: rotated into that window's graph frame it is the
    final pass's ``velocity_mpf`` to the last bits; other classes get NaN."""
    from tracker.sequence import Sequence

    seq = Sequence(kitti_root, "0003", kitti_root / "detections" / "pointrcnn" / "Car")
    n = 60
    dets = seq.detections[seq.detections.frame < n]
    rng = np.random.default_rng(0)
    cls = dets.cls.copy()
    cls[rng.random(len(dets)) < 0.1] = "Pedestrian"
    dets = dets.replace(cls=cls)[rng.permutation(len(dets))]
    model, config = load_model(Path(__file__).resolve().parents[2] / "tracker" / "models"
                               / "learned_car.npz")
    config = replace(config, window=20, overlap=5)
    poses = _turning_poses(n)
    tracker = Tracker(model, config)
    out = tracker.track_detections(dets, n, poses)
    velocity = tracker.first_pass_velocities(dets, n, poses)
    assert velocity.shape == (len(dets), 3)
    assert np.isnan(velocity[dets.cls == "Pedestrian"]).all()
    cars = np.flatnonzero(dets.cls == "Car")
    selected = cars[np.argsort(dets.frame[cars], kind="stable")]   # TrackingOutput.detections
    assert len(out.windows) > 2
    checked = 0
    for record in out.windows:
        first, stop = record.output_frames
        frame = record.graph.detections.frame
        mine = (frame >= first) & (frame < stop)
        rotation = poses[record.graph.reference_frame, :3, :3]
        in_graph = velocity[selected[record.detection_index[mine]]] @ rotation
        np.testing.assert_allclose(in_graph, record.velocity_mpf[mine], rtol=0, atol=1e-12)
        checked += int(np.isfinite(in_graph[:, 0]).sum())
    assert checked > 100
    assert np.isfinite(velocity[dets.cls == "Car", 0]).sum() == checked
