"""The simulated sample world: loads through the foundation, sensors agree with the labels, the
simulated detector's errors follow the conditions, output is deterministic; the command
(python -m workbench.generate: its checks, the writer rule, Ctrl-C) and the sample rendered on
first use.

Small worlds (2 sequences x 30 frames, half LIDAR density, with masks) at two seeds: the
generator's claims must hold for any draw, not for one. Sequence 0000 is the daytime street,
0001 the night.
"""

from __future__ import annotations

import hashlib
import json
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import psutil
import pytest

from tests.commands import REPO, assert_user_error, start_cli, wait_for
from tests.workbench.conftest import CONFIG, FRAMES
from tracker.boxes import BoxesCam
from tracker.calib import kitti_reference_calib
from tracker.geometry import rotation_y, truncation_fraction
from tracker.kitti import load_detections, load_image, load_seqmap
from tracker.sequence import Sequence, list_sequences, objects
from workbench.sim import detector
from workbench.sim.cli.generate import main
from workbench.sim.generate import GenerateConfig, generate
from workbench.sim.world import build_world

SEEDS = (CONFIG.seed, 0)


@pytest.fixture(scope="module", params=SEEDS, ids=[f"seed{s}" for s in SEEDS])
def world(request, world_root, tmp_path_factory) -> Path:
    """The session's world (shared with the replay tests), then one at another seed."""
    if request.param == CONFIG.seed:
        return world_root
    return generate(tmp_path_factory.mktemp(f"sim-seed{request.param}") / "world",
                    replace(CONFIG, seed=request.param), progress=False, workers=1)


def _seed(root: Path) -> int:
    return json.loads((root / "generator_config.json").read_text())["seed"]


def _truth(root: Path, name: str) -> dict[str, np.ndarray]:
    lines = (root / "sim_truth" / f"{name}.csv").read_text().splitlines()
    header = lines[0].split(",")
    rows = [line.split(",") for line in lines[1:]]
    out = {}
    for i, key in enumerate(header):
        column = [r[i] for r in rows]
        out[key] = np.array(column) if key == "type" else np.array(column, dtype=np.float64)
    return out


def _mask(root: Path, name: str, frame: int) -> np.ndarray:
    import cv2

    return cv2.imread(str(root / "sim_truth" / "masks" / name / f"{frame:06d}.png"),
                      cv2.IMREAD_UNCHANGED).astype(np.int64) - 1


def _points_in_boxes(points_cam: np.ndarray, boxes: BoxesCam, margin_m: float = 0.1,
                     above_ground_m: float = 0.08) -> np.ndarray:
    """(N,) count of points inside each box (grown by ``margin_m``, ground slab excluded)."""
    counts = np.zeros(len(boxes), np.int64)
    R = rotation_y(boxes.rotation_y_rad)
    for i in range(len(boxes)):
        local = (points_cam - boxes.xyz_cam_m[i]) @ R[i]          # R^T (p - t), row vectors
        h, w, l = boxes.hwl_m[i]
        inside = ((np.abs(local[:, 0]) <= l / 2 + margin_m)
                  & (np.abs(local[:, 2]) <= w / 2 + margin_m)
                  & (local[:, 1] <= -above_ground_m) & (local[:, 1] >= -h - margin_m))
        counts[i] = int(inside.sum())
    return counts


# ---------------------------------------------------------------------------------------- loading
@pytest.mark.slow
def test_loads_through_the_foundation_loaders(world: Path) -> None:
    assert list_sequences(world) == ["0000", "0001"]
    seq = Sequence(world, "0000", detections=world / "detections" / "sim" / "Car")
    assert seq.num_frames == FRAMES
    assert all(seq.sensors.values())
    frame = seq.frame(5)
    points = frame.points_velo()
    assert points.dtype == np.float32 and points.shape[1] == 4
    assert 20_000 < len(points) < 80_000                # half density: 64 x 1000 rays
    assert 0.0 <= points[:, 3].min() and points[:, 3].max() <= 1.0
    image = frame.image()
    assert image.shape == (375, 1242, 3) and image.dtype == np.uint8
    gt = objects(seq.gt)
    assert {"Car", "Pedestrian"} <= set(gt.cls)
    assert len(seq.detections) > FRAMES and set(seq.detections.cls) == {"Car"}
    # Both detection formats hold the same boxes.
    for cls in ("Car", "Pedestrian", "Cyclist"):
        a = load_detections(world / "detections" / "sim" / cls / "0000.txt")
        b = load_detections(world / "detections" / "sim_kitti" / cls / "0000.txt")
        assert len(a) == len(b)
        np.testing.assert_allclose(a.xyz_cam_m, b.xyz_cam_m, atol=1e-3)
        np.testing.assert_allclose(a.score, b.score, atol=1e-3)


def test_oxts_give_back_the_simulated_poses(world: Path) -> None:
    sim = build_world(0, FRAMES, np.random.default_rng([_seed(world), 0, 0, 0]))
    poses = Sequence(world, "0000").poses
    np.testing.assert_allclose(poses, sim.T_world_from_imu(), atol=1e-5)
    assert np.allclose(poses[0], np.eye(4))
    travelled = np.linalg.norm(poses[-1, :3, 3])
    assert 15.0 < travelled < 40.0                      # about 8 m/s for 3 s


def test_scores_are_logits_and_labels_follow_kitti_conventions(world: Path) -> None:
    seq = Sequence(world, "0000", detections=world / "detections" / "sim" / "Car")
    scores = seq.detections.score
    # PointRCNN's released range on the KITTI train split: [-0.85, 16.4].
    assert scores.min() >= detector.SCORE_MIN and scores.max() <= detector.SCORE_MAX
    assert scores.max() > 10.0
    gt = objects(seq.gt)
    assert set(np.unique(gt.occlusion)) <= {0, 1, 2, 3} and (gt.occlusion >= 1).any()
    assert ((gt.truncation >= 0) & (gt.truncation <= 1)).all()
    # Truncation is the projected box's fraction outside the image.
    P2 = kitti_reference_calib().P2
    np.testing.assert_allclose(gt.truncation, truncation_fraction(gt, P2), atol=0.006)
    assert (gt.truncation > 0.1).any()
    dontcare = seq.gt[seq.gt.is_dontcare]
    assert len(dontcare) > 0 and (dontcare.height_px < 14.0).all()


# ----------------------------------------------------------------------------------------- camera
def test_gt_boxes_fall_on_rendered_object_pixels(world: Path) -> None:
    import cv2

    seq = Sequence(world, "0000")
    inside_fractions, fill_fractions, edge_ratio = [], [], []
    for f in range(0, FRAMES, 5):
        mask = _mask(world, "0000", f)
        gray = cv2.cvtColor(load_image(seq.image_path(f)), cv2.COLOR_RGB2GRAY).astype(float)
        gradient = np.hypot(cv2.Sobel(gray, cv2.CV_64F, 1, 0), cv2.Sobel(gray, cv2.CV_64F, 0, 1))
        gt = objects(seq.frame(f).gt)
        for i in range(len(gt)):
            if gt.occlusion[i] != 0 or gt.truncation[i] > 0.2 or gt.height_px[i] < 25:
                continue
            pixels = mask == gt.track_id[i]
            ys, xs = np.nonzero(pixels)
            x1, y1, x2, y2 = gt.box2d_px[i]
            inside = (xs >= x1 - 1) & (xs <= x2 + 1) & (ys >= y1 - 1) & (ys <= y2 + 1)
            inside_fractions.append(inside.mean())
            fill_fractions.append(pixels.sum() / ((x2 - x1) * (y2 - y1)))
            # The object's outline in the mask is an edge in the rendered image.
            edge = pixels ^ cv2.erode(pixels.astype(np.uint8), np.ones((3, 3))).astype(bool)
            edge_ratio.append(gradient[edge].mean() / gradient.mean())
    assert len(inside_fractions) >= 10
    assert np.mean(inside_fractions) > 0.98
    assert np.mean(fill_fractions) > 0.45
    assert np.median(edge_ratio) > 1.5


def test_cars_have_distinct_appearance(world: Path) -> None:
    seq = Sequence(world, "0000")
    f = 10
    image = load_image(seq.image_path(f)).astype(float)
    mask = _mask(world, "0000", f)
    gt = objects(seq.frame(f).gt)
    cars = gt[(gt.cls == "Car") & (gt.occlusion <= 1) & (gt.height_px > 30)]
    colours = np.array([image[mask == t].mean(axis=0) for t in cars.track_id])
    assert len(colours) >= 4
    distances = np.linalg.norm(colours[:, None] - colours[None], axis=-1)
    assert np.median(distances[np.triu_indices(len(colours), 1)]) > 20.0


def test_night_is_dark_noisy_and_has_an_exposure_jump(world: Path) -> None:
    day = [load_image(Sequence(world, "0000").image_path(f)).mean() for f in (2, 10)]
    night = Sequence(world, "0001")
    means = np.array([load_image(night.image_path(f)).mean() for f in range(FRAMES)])
    assert means[:10].mean() < 0.6 * np.mean(day)
    scenes = json.loads((world / "scenes.json").read_text())
    info = scenes["sequences"][1]
    assert info["lighting"] == "night" and len(info["exposure"]) == FRAMES
    jump = next(e for e in info["events"] if e["kind"] == "exposure_jump")
    start = jump["frame_ranges"][0][0]
    assert info["exposure"][start] > 2.5 * info["exposure"][start - 1]
    # The image brightens suddenly there: its largest frame-to-frame brightening, by > 30 %
    # (tone mapping compresses the 3x gain to about 1.5x, depending on the scene's content).
    ratio = means[1:] / means[:-1]
    assert np.argmax(ratio) + 1 == start and ratio[start - 1] > 1.3


# ------------------------------------------------------------------------------------------ LIDAR
def test_lidar_points_fall_inside_gt_boxes_fewer_when_occluded_or_far(world: Path) -> None:
    seq = Sequence(world, "0000")
    truth = _truth(world, "0000")
    T = seq.calib.T_cam_from_velo
    in_box, on_actor, dist, occ = [], [], [], []
    for f in range(0, FRAMES, 3):
        points = seq.frame(f).points_velo()[:, :3].astype(np.float64)
        points_cam = points @ T[:3, :3].T + T[:3, 3]
        gt = objects(seq.frame(f).gt)
        counts = _points_in_boxes(points_cam, gt)
        rows = truth["frame"] == f
        by_track = dict(zip(truth["track_id"][rows].astype(int), truth["lidar_points"][rows],
                            strict=True))
        in_box += counts.tolist()
        on_actor += [by_track[int(t)] for t in gt.track_id]
        dist += gt.distance_m.tolist()
        occ += gt.occlusion.tolist()
    in_box, on_actor = np.array(in_box), np.array(on_actor)
    dist, occ = np.array(dist), np.array(occ)
    # Points that hit an object lie in its box (a few ground-slab points are excluded).
    hit = on_actor > 20
    assert (in_box[hit] >= 0.8 * on_actor[hit]).mean() > 0.95
    assert (in_box[hit] <= 1.2 * on_actor[hit] + 5).mean() > 0.95
    near = (dist < 25) & (occ == 0)
    far = dist > 50
    assert near.sum() >= 5 and far.sum() >= 5
    assert np.median(in_box[near]) > 10 * max(np.median(in_box[far]), 1)
    assert np.median(in_box[far]) < 40
    mid = (dist > 8) & (dist < 40)
    assert np.median(in_box[mid & (occ == 0)]) > 1.5 * np.median(in_box[mid & (occ == 2)])


def test_occlusion_labels_agree_with_ray_hits(world: Path) -> None:
    """Re-derive each object's silhouette by casting rays at its label box alone (a fresh
    Open3D scene with only its mesh) and its visible part from the written mask."""
    import open3d as o3d

    from workbench.sim.labels import occlusion_level
    from workbench.sim.scene import T_cam_from_box, actor_mesh_local, camera_rig

    sim = build_world(0, FRAMES, np.random.default_rng([_seed(world), 0, 0, 0]))
    seq = Sequence(world, "0000")
    rig = camera_rig(seq.calib, (1242, 375), scale=2)
    u, v = rig.uv_px[..., 0], rig.uv_px[..., 1]
    agree, total, frac_errors = 0, 0, []
    truth = _truth(world, "0000")
    for f in (4, 14, 24):
        mask = _mask(world, "0000", f)
        gt = objects(seq.frame(f).gt)
        for i in range(len(gt)):
            x1, y1, x2, y2 = gt.box2d_px[i]
            sel = (u >= x1 - 1) & (u <= x2 + 1) & (v >= y1 - 1) & (v <= y2 + 1)
            if sel.sum() < 30:
                continue
            kind = sim.actors[int(gt.track_id[i])].kind
            verts, tris, _ = actor_mesh_local(kind, gt.hwl_m[i])
            T = T_cam_from_box(gt[i])[0]
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(o3d.core.Tensor((verts @ T[:3, :3].T + T[:3, 3])
                                                .astype(np.float32)),
                                o3d.core.Tensor(tris.astype(np.uint32)))
            dirs = rig.dirs_cam[sel]
            rays = np.concatenate([np.broadcast_to(rig.centre_cam, dirs.shape), dirs], axis=1)
            hit = np.isfinite(scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))[
                "t_hit"].numpy())
            if hit.sum() < 10:
                continue
            px = np.minimum(rig.uv_px[sel][hit].astype(int), [1241, 374])
            visible = (mask[px[:, 1], px[:, 0]] == gt.track_id[i]).sum()
            frac = 1.0 - visible / hit.sum()
            level = int(occlusion_level(np.array([frac]), np.array([visible]))[0])
            total += 1
            agree += level == gt.occlusion[i]
            row = (truth["frame"] == f) & (truth["track_id"] == gt.track_id[i])
            frac_errors.append(abs(frac - truth["occluded_fraction"][row][0]))
    assert total >= 20
    assert agree / total > 0.9
    assert np.quantile(frac_errors, 0.9) < 0.08


# --------------------------------------------------------------------------------------- detector
def _match(gt: BoxesCam, dets: BoxesCam) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Greedy BEV-centre matching within one frame: (G,) matched flags, (G,) centre errors,
    (D,) detection matched flags."""
    matched_gt = np.zeros(len(gt), bool)
    error = np.full(len(gt), np.nan)
    matched_det = np.zeros(len(dets), bool)
    if len(gt) and len(dets):
        d = np.linalg.norm(gt.xyz_cam_m[:, None, [0, 2]] - dets.xyz_cam_m[None, :, [0, 2]],
                           axis=-1)
        gate = 1.5 + 0.04 * gt.distance_m[:, None]
        d = np.where(d < gate, d, np.inf)
        for g, k in zip(*np.unravel_index(np.argsort(d, axis=None), d.shape), strict=True):
            if not np.isfinite(d[g, k]):
                break
            if matched_gt[g] or matched_det[k]:
                continue
            matched_gt[g], matched_det[k], error[g] = True, True, d[g, k]
    return matched_gt, error, matched_det


def _detector_records(root: Path, name: str) -> dict[str, np.ndarray]:
    seq = Sequence(root, name, detections=root / "detections" / "sim" / "Car")
    truth = _truth(root, name)
    rec = {k: [] for k in ("found", "error", "dist", "occ", "dark", "tp_score", "fp_score")}
    for f in range(FRAMES):
        frame = seq.frame(f)
        gt = objects(frame.gt)
        gt = gt[np.isin(gt.cls, ["Car", "Van"])]
        found, error, det_matched = _match(gt, frame.detections)
        rows = truth["frame"] == f
        dark = dict(zip(truth["track_id"][rows].astype(int), truth["darkness"][rows],
                        strict=True))
        rec["found"] += found.tolist()
        rec["error"] += error.tolist()
        rec["dist"] += gt.distance_m.tolist()
        rec["occ"] += gt.occlusion.tolist()
        rec["dark"] += [dark[int(t)] for t in gt.track_id]
        rec["tp_score"] += frame.detections.score[det_matched].tolist()
        rec["fp_score"] += frame.detections.score[~det_matched].tolist()
    return {k: np.array(v) for k, v in rec.items()}


def test_detector_errors_move_with_distance_and_occlusion(world: Path) -> None:
    day = _detector_records(world, "0000")
    easy = (day["dist"] < 30) & (day["occ"] == 0)
    far = day["dist"] > 50
    occluded = (day["occ"] == 2) & (day["dist"] < 40)
    assert easy.sum() > 30 and far.sum() > 20 and occluded.sum() > 20
    miss = 1.0 - day["found"]
    assert miss[easy].mean() < 0.15
    assert miss[far].mean() > miss[easy].mean() + 0.15
    # PointRCNN misses 2-19 % of the largely occluded cars within 40 m (KITTI train split, by
    # distance bin) and about 1 % of the visible ones: the calibrated detector too.
    assert miss[occluded].mean() > miss[easy].mean()
    # Position errors grow with distance.
    assert np.nanmedian(day["error"][far]) > 2 * np.nanmedian(day["error"][easy])
    # Scores are correlated with correctness: false positives score lower.
    assert len(day["fp_score"]) > 5
    assert np.median(day["tp_score"]) > np.median(day["fp_score"]) + 3.0


def test_detector_misses_follow_its_difficulty_model(world: Path) -> None:
    """Every labelled object's detection is a draw with P(detect) = sigmoid(base - difficulty):
    over all objects of both sequences the number detected is within 4 standard deviations of
    the model's expectation, overall and among dark objects (a test of the outcomes against the
    model, which holds for any seed, unlike a fixed gap between two small samples)."""
    rows = [_truth(world, name) for name in ("0000", "0001")]
    t = {k: np.concatenate([r[k] for r in rows]) for k in rows[0]}
    cls = np.array([detector.DETECTED_CLASSES.get(c, "") for c in t["type"]])
    counted = cls != ""
    p = detector.detection_probability(t["distance_m"], t["occluded_fraction"], t["darkness"],
                                       t["truncation"], t["lidar_points"], cls)
    for subset in (counted, counted & (t["darkness"] > 0.5)):
        assert subset.sum() > 40
        expected, sd = p[subset].sum(), np.sqrt((p[subset] * (1 - p[subset])).sum())
        assert abs(t["detected"][subset].sum() - expected) < 4 * sd + 1


def test_darkness_raises_the_miss_probability_of_the_detector_model() -> None:
    """The model itself: a near, unoccluded, well-sampled car is missed about 1 % of the time
    when lit and 5x as often or more in the dark (darkness 0.8), and more with every condition."""
    near = dict(distance_m=np.array([15.0]), occluded_fraction=np.array([0.0]),
                truncation=np.array([0.0]), lidar_points=np.array([400.0]))
    miss = [1 - 1 / (1 + np.exp(-(detector._BASE["Car"]
                                 - detector.difficulty(dark=np.array([d]), **near)[0])))
            for d in (0.0, 0.8)]
    assert miss[0] < 0.015 and miss[1] > 5 * miss[0]
    worse = {"distance_m": 45.0, "occluded_fraction": 0.5, "truncation": 0.6, "lidar_points": 5.0}
    for name, value in worse.items():
        harder = detector.difficulty(dark=np.array([0.0]), **{**near, name: np.array([value])})
        assert harder[0] > detector.difficulty(dark=np.array([0.0]), **near)[0], name


# ----------------------------------------------------------------------- determinism and metadata
def _digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.slow
def test_same_seed_gives_identical_bytes(tmp_path: Path) -> None:
    args = ["--seqs", "2", "--frames", "4", "--seed", "11", "--lidar-density", "0.25",
            "--quiet"]
    assert main(["--out", str(tmp_path / "a"), "--workers", "1", *args]) == 0
    assert main(["--out", str(tmp_path / "b"), "--workers", "2", *args]) == 0
    a, b = _digest(tmp_path / "a"), _digest(tmp_path / "b")
    assert len(a) > 20 and a == b
    main(["--out", str(tmp_path / "c"), "--workers", "1",
          *[x if x != "11" else "12" for x in args]])
    c = _digest(tmp_path / "c")
    changed = [k for k in a if k.endswith(".png") and a[k] != c.get(k)]
    assert changed


def test_scenes_metadata_describes_the_failure_modes(world: Path) -> None:
    scenes = json.loads((world / "scenes.json").read_text())
    first, second = scenes["sequences"]
    assert first["lighting"] == "day" and second["lighting"] == "night"
    kinds = {e["kind"] for e in first["events"] if e["frame_ranges"]}
    assert {"occlusion", "truncation", "distance"} <= kinds
    for e in first["events"]:
        for a, b in e["frame_ranges"]:
            assert 0 <= a <= b < FRAMES
    readme = (world / "README.md").read_text()
    assert "Sequence 0000" in readme and "exposure_jump" in readme


# -------------------------------------------------- the command: options, the writer rule, Ctrl-C
def test_a_negative_seed_is_one_line(tmp_path: Path) -> None:
    """``--seed -1`` was an internal error (numpy seeds from non-negative integers only)."""
    proc = subprocess.run([sys.executable, "-m", "workbench.generate", "--out",
                           str(tmp_path / "w"), "--seed", "-1"], cwd=REPO, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines() == ["error: --seed must be an integer >= 0, got -1"]
    assert not (tmp_path / "w").exists()


def test_a_sequence_count_out_of_range_is_one_line(call):
    generate = call("workbench.generate", "--out", "/nonexistent-dir/x", "--seqs", "0")
    assert_user_error(generate, "--seqs")


def test_generate_refuses_an_existing_world_or_replaces_it_whole(call, tmp_path):
    out = tmp_path / "world"
    args = ["--seqs", "1", "--frames", "2", "--lidar-density", "0.05", "--workers", "1",
            "--quiet"]
    assert call("workbench.generate", "--out", out, *args).returncode == 0
    assert load_seqmap(out / "training" / "seqmap.txt") == {"0000": 2}
    stale = out / "training" / "label_02" / "0007.txt"
    stale.write_text("stale\n")
    assert_user_error(call("workbench.generate", "--out", out, *args), "earlier output")
    assert stale.exists()
    assert call("workbench.generate", "--out", out, "--overwrite", *args).returncode == 0
    assert not stale.exists() and (out / "training" / "label_02" / "0000.txt").is_file()


@pytest.mark.slow
def test_ctrl_c_stops_a_render_at_once_with_one_line(tmp_path):
    out = tmp_path / "world"
    proc = start_cli("workbench.generate", "--out", out, "--seqs", "1", "--frames", "20",
                     "--lidar-density", "0.05", "--workers", "2", "--quiet")
    tmp = tmp_path / f".world.tmp-{proc.pid}"
    wait_for(lambda: any(tmp.glob("training/image_02/0000/*.png")) or proc.poll() is not None,
             what="the workers' first frames")
    assert proc.poll() is None
    workers = psutil.Process(proc.pid).children(recursive=True)
    for p in [psutil.Process(proc.pid), *workers]:   # a terminal's Ctrl-C reaches them all
        p.send_signal(signal.SIGINT)
    start = time.monotonic()
    _, err = proc.communicate(timeout=30)
    assert time.monotonic() - start < 5.0
    assert proc.returncode == 130, err
    assert "Traceback" not in err and err.strip().splitlines() == ["interrupted"]
    assert not out.exists() and not tmp.exists()
    _, alive = psutil.wait_procs(workers, timeout=10)
    assert not alive


# -------------------------------------------------------------- the sample, rendered on first use
def test_ensure_sample_data_renders_once_and_regenerates_when_stale(tmp_path: Path,
                                                                    capsys) -> None:
    from workbench.sim.sample_data import STAMP_NAME, ensure_sample_data

    config = GenerateConfig(num_sequences=1, num_frames=2, lidar_density=0.1)
    root = tmp_path / "rendered"
    assert ensure_sample_data(root, config, workers=1) == root
    assert "rendering the simulated KITTI world" in capsys.readouterr().err
    stamp = root / STAMP_NAME
    assert stamp.read_text().strip() == config.stamp()
    assert (root / "training" / "image_02" / "0000" / "000001.png").is_file()
    assert not list(tmp_path.glob(".rendered.tmp-*"))
    ensure_sample_data(root, config, workers=1)
    assert capsys.readouterr().err == ""                       # complete: nothing to do
    stamp.write_text("stale\n")
    ensure_sample_data(root, config, workers=1)
    assert "out of date" in capsys.readouterr().err
    assert stamp.read_text().strip() == config.stamp()


SMALL = GenerateConfig(num_sequences=1, num_frames=2, lidar_density=0.1)


SMALL_ARGS = ["--seqs", "1", "--frames", "2", "--lidar-density", "0.1", "--workers", "1",
              "--quiet"]


def test_a_world_generated_by_hand_with_the_samples_config_is_the_sample(tmp_path: Path,
                                                                         capsys) -> None:
    """``python -m workbench.generate --out sample_data/rendered`` (sample_data/README.md)
    with the sample's config ends with the same version stamp, so the tools use it as it is
    instead of rendering it again (and replacing it)."""
    from workbench.sim.sample_data import ensure_sample_data

    root = tmp_path / "rendered"
    assert main(["--out", str(root), *SMALL_ARGS]) == 0
    before = _digest(root)
    capsys.readouterr()
    assert ensure_sample_data(root, SMALL, workers=1) == root
    assert capsys.readouterr().err == ""                     # nothing rendered
    assert _digest(root) == before


def test_an_out_of_date_sample_never_takes_what_it_did_not_write(tmp_path: Path,
                                                                 capsys) -> None:
    """The writer rule holds for the sample too: an out-of-date sample holding a file put
    there by hand is not re-rendered over it (the file was deleted with the old sample); once
    the file is moved out it is, and then carries the generator's stamp; a sample rendered
    before worlds carried that stamp is recognised by its version stamp and replaced."""
    from tracker.errors import DataError
    from tracker.outputs import STAMP, read_stamp
    from workbench.sim.sample_data import STAMP_NAME, ensure_sample_data

    root = tmp_path / "rendered"
    ensure_sample_data(root, SMALL, workers=1)
    assert read_stamp(root)["written_by"] == "python -m workbench.generate"
    (root / STAMP_NAME).write_text("stale\n")
    (root / "my_notes.txt").write_text("keep")
    with pytest.raises(DataError, match="my_notes.txt, which python -m workbench.generate did "
                                        "not write"):
        ensure_sample_data(root, SMALL, workers=1)
    assert (root / "my_notes.txt").read_text() == "keep"
    (root / "my_notes.txt").unlink()
    (root / STAMP).unlink()                 # as a sample rendered before the stamps was
    capsys.readouterr()
    ensure_sample_data(root, SMALL, workers=1)
    assert "out of date" in capsys.readouterr().err
    assert (root / STAMP_NAME).read_text().strip() == SMALL.stamp()
    assert read_stamp(root)["written_by"] == "python -m workbench.generate"


RENDER = ("import sys; from pathlib import Path; "
          "from workbench.sim.generate import GenerateConfig; "
          "from workbench.sim.sample_data import ensure_sample_data; "
          "ensure_sample_data(Path(sys.argv[1]), GenerateConfig(num_sequences=1, "
          "num_frames=20, seed=2, lidar_density=0.05), workers=2)")


def start_render(root: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", RENDER, str(root)], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.slow
def test_killed_render_leaves_no_workers_and_two_next_renders_clean_up_once(tmp_path):
    root = tmp_path / "sample" / "rendered"
    killed = start_render(root)
    stale = root.parent / f".rendered.tmp-{killed.pid}"
    wait_for(lambda: any(stale.glob("training/image_02/0000/*.png")) or killed.poll() is not None,
             what="the workers' first frames")
    assert killed.poll() is None
    workers = psutil.Process(killed.pid).children(recursive=True)
    assert workers
    killed.kill()                                    # SIGKILL: no cleanup code runs
    killed.communicate(timeout=10)
    _, alive = psutil.wait_procs(workers, timeout=10)
    assert not alive, f"workers outlived their parent: {alive}"
    assert stale.is_dir()                            # left behind, for the next start
    # Two first renders at once: the first removes the stale folder and renders, the second
    # waits for its lock and then uses that sample.
    first = start_render(root)
    wait_for(lambda: (root.parent / f".rendered.tmp-{first.pid}").exists()
             or first.poll() is not None, what="the first render")
    second = start_render(root)
    errs = [p.communicate(timeout=300)[1] for p in (first, second)]
    assert [first.returncode, second.returncode] == [0, 0], errs
    assert "removed 1 temporary folder(s) of an interrupted render" in errs[0]
    assert sum("rendering the simulated KITTI world" in e for e in errs) == 1, errs
    assert "waiting for it" in errs[1]
    assert not stale.exists() and (root / ".stamp").is_file()
    assert sorted(p.name for p in root.parent.iterdir()) == [".rendered.lock", "rendered"]
