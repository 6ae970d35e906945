"""Reliability (issue 9): no silent wrong result, no traceback for a user's mistake, no
half-written output. One section per item of the issue; commands run as real subprocesses
(signals, interrupts, exit codes) on real files: the KITTI train split where it is needed
(skipped without it), small synthetic roots and a tiny simulated world otherwise.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tracker.boxes import MAX_ABS_SCORE, MAX_ABS_XZ_M, MAX_SIZE_M, BoxesCam
from tracker.calib import kitti_reference_calib, write_calib
from tracker.cli.common import run_command
from tracker.config import LONG_SEQUENCE_WINDOW, TrackerConfig, effective_window
from tracker.costs import SpatialCostModel
from tracker.errors import DataError
from tracker.graph import GraphConfig, build_graph
from tracker.kitti import (
    load_detections,
    load_seqmap,
    load_tracking_file,
    write_detections,
    write_results,
    write_seqmap,
    write_tracking_file,
)
from tracker.model_io import default_model_path, load_model
from tracker.outputs import STAMP, write_stamp
from tracker.oxts import load_oxts
from tracker.sequence import Sequence
from tracker.solve import THETA_LIMIT, solve
from tracker.tracking import Tracker

REPO = Path(__file__).resolve().parents[1]
CAR_DETS = "detections/pointrcnn/Car"


# ------------------------------------------------------------------------------- helpers
def run_cli(module: str, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "RERUN"}
    return subprocess.run([sys.executable, "-m", module, *map(str, args)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=timeout)


def listing(folder: Path) -> list[str]:
    """The entries of an output folder, without the writer's stamp (tracker.outputs.STAMP)."""
    return sorted(p.name for p in folder.iterdir() if p.name != STAMP)


def start_cli(module: str, *args: str) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k != "RERUN"}
    return subprocess.Popen([sys.executable, "-m", module, *map(str, args)], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


MAINS = {"tracker.track": "tracker.cli.track", "tracker.evaluate": "tracker.cli.evaluate",
         "tracker.fit": "tracker.cli.fit", "workbench.replay": "workbench.replay.cli",
         "workbench.generate": "workbench.sim.generate"}


@pytest.fixture
def call(capsys, monkeypatch):
    """Run a command's ``main(argv)`` in this process (the same ``run_command`` wrapper as
    ``python -m``, without a fresh interpreter's start-up): returns its code and output."""
    import importlib

    monkeypatch.delenv("RERUN", raising=False)

    def run(module: str, *args) -> subprocess.CompletedProcess:
        capsys.readouterr()
        code = importlib.import_module(MAINS[module]).main([str(a) for a in args])
        out, err = capsys.readouterr()
        return subprocess.CompletedProcess([module, *args], code, out, err)

    return run


def assert_user_error(proc: subprocess.CompletedProcess, *snippets: str) -> str:
    """Exit 2, one ``error:`` line naming every snippet, no traceback; returns the line."""
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert "Traceback" not in proc.stderr, proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, proc.stderr
    for snippet in snippets:
        assert snippet in errors[0], (snippet, errors[0])
    return errors[0]


def scene(rng: np.random.Generator, n_frames: int = 20, n_objects: int = 4,
          n_false: int = 6) -> BoxesCam:
    """Cars on straight lines (noisy, some missed) plus scattered false positives."""
    start = np.column_stack([rng.uniform(-15, 15, n_objects), np.full(n_objects, 1.6),
                             rng.uniform(10, 40, n_objects)])
    velocity = np.column_stack([rng.uniform(-0.3, 0.3, n_objects), np.zeros(n_objects),
                                rng.uniform(-0.8, 0.8, n_objects)])
    frame = np.repeat(np.arange(n_frames), n_objects)
    obj = np.tile(np.arange(n_objects), n_frames)
    seen = rng.random(len(frame)) > 0.15
    frame, obj = frame[seen], obj[seen]
    xyz = start[obj] + velocity[obj] * frame[:, None] + rng.normal(0, 0.08, (len(obj), 3))
    score = rng.normal(4.0, 2.0, len(obj))
    false_frame = rng.integers(0, n_frames, n_false)
    false_xyz = np.column_stack([rng.uniform(-20, 20, n_false), np.full(n_false, 1.6),
                                 rng.uniform(8, 45, n_false)])
    frame = np.concatenate([frame, false_frame])
    xyz = np.concatenate([xyz, false_xyz])
    score = np.concatenate([score, rng.normal(-0.5, 0.5, n_false)])
    n = len(frame)
    order = np.argsort(frame, kind="stable")
    top = rng.uniform(120, 200, n)
    box2d = np.column_stack([rng.uniform(0, 1000, n), top, rng.uniform(1000, 1200, n),
                             top + rng.uniform(30, 120, n)])
    return BoxesCam.create(xyz_cam_m=xyz, hwl_m=np.tile([1.5, 1.6, 3.9], (n, 1)),
                           rotation_y_rad=np.full(n, 0.1), frame=frame, cls_name=["Car"] * n,
                           score=score, box2d_px=box2d)[order]


def write_root(root: Path, frames: dict[str, int], seed: int = 0, seqmap: bool = True,
               labels: bool = False) -> Path:
    """A detection-only dataset (calib, seqmap, PointRCNN detections); returns the dets dir."""
    dets_dir = root / "dets"
    for k, (name, n_frames) in enumerate(frames.items()):
        write_calib_file(root / "training" / "calib" / f"{name}.txt")
        dets = scene(np.random.default_rng(seed + k), n_frames=n_frames)
        write_detections(dets_dir / f"{name}.txt", dets)
        if labels:
            gt = dets[dets.score > 1.0].replace(track_id=np.arange(int((dets.score > 1).sum())))
            write_tracking_file(root / "training" / "label_02" / f"{name}.txt", gt,
                                with_score=False)
    if seqmap:
        write_seqmap(root / "training" / "seqmap.txt", frames)
    return dets_dir


def write_calib_file(path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_calib(path, kitti_reference_calib())


def track_partition(tracks: BoxesCam) -> set[frozenset]:
    """Tracks as a set of sets of (frame, rounded position): ids renumbered away."""
    key = [(int(f), *np.round(x, 4).tolist()) for f, x in zip(tracks.frame, tracks.xyz_cam_m,
                                                                  strict=True)]
    groups: dict[int, set] = {}
    for tid, k in zip(tracks.track_id.tolist(), key, strict=True):
        groups.setdefault(tid, set()).add(k)
    return {frozenset(g) for g in groups.values()}


@pytest.fixture(scope="module")
def tiny_world(tmp_path_factory) -> Path:
    """One simulated sequence of 12 frames (LIDAR, images, oxts, labels, detections)."""
    from workbench.sim.generate import GenerateConfig, generate

    return generate(tmp_path_factory.mktemp("tiny") / "world",
                    GenerateConfig(num_sequences=1, num_frames=12, seed=1, lidar_density=0.1),
                    progress=False, workers=1)


# ------------------------------------------------------------ 1. one outlier, bounded costs
EXTREMES = {          # rows far from everything, values an outlier might carry
    "score 1e15": dict(xyz=[300.0, 1.6, 300.0], score=1e15),
    "score -1e15": dict(xyz=[300.0, 1.6, 300.0], score=-1e15),
    "x 1e17": dict(xyz=[1e17, 1.6, 20.0], score=5.0),
    "z 1e17 and size 1e6": dict(xyz=[0.0, 1.6, 1e17], score=5.0, hwl=[1e6, 1e6, 1e6]),
    "at the limits": dict(xyz=[-MAX_ABS_XZ_M, 1.6, MAX_ABS_XZ_M], score=MAX_ABS_SCORE,
                          hwl=[MAX_SIZE_M] * 3),
}


def with_row(dets: BoxesCam, frame: int, xyz, score, hwl=(1.5, 1.6, 3.9)) -> BoxesCam:
    row = BoxesCam.create(xyz_cam_m=[xyz], hwl_m=[hwl], rotation_y_rad=[0.1], frame=[frame],
                          cls_name=["Car"], score=[score], box2d_px=[[10, 150, 60, 200]])
    both = BoxesCam.concatenate([dets, row])
    return both[np.argsort(both.frame, kind="stable")]


def assignment(dets: BoxesCam, solver: str, model: SpatialCostModel
               ) -> tuple[set, set, np.ndarray]:
    """(chosen detections, chosen links) as position keys, and theta, of one exact solve."""
    graph = build_graph(dets, GraphConfig(max_gap=3))
    costs = model.costs(graph)
    sol = solve(graph, costs, solver)
    key = [(int(f), *np.round(x, 6).tolist()) for f, x in zip(graph.detections.frame,
                                                                  graph.detections.xyz_cam_m,
                                                                  strict=True)]
    chosen = {key[i] for i in np.flatnonzero(sol.y[graph.det_slice])}
    link_on = np.flatnonzero(sol.y[graph.link_slice])
    links = {(key[graph.link_src[i]], key[graph.link_dst[i]]) for i in link_on}
    return chosen, links, costs.vector()


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), which=st.sampled_from(sorted(EXTREMES)),
       frame=st.integers(0, 19))
def test_one_extreme_row_changes_no_other_assignment(seed, which, frame):
    """Costs are bounded by construction: an outlier the readers would reject, given to the
    cost model and the solvers directly, moves nothing else, and LP and MCF still agree."""
    model, _ = load_model(default_model_path("Car"))
    dets = scene(np.random.default_rng(seed))
    extreme = EXTREMES[which]
    polluted = with_row(dets, frame, extreme["xyz"], extreme["score"],
                        extreme.get("hwl", (1.5, 1.6, 3.9)))
    row_key = (frame, *np.round(np.asarray(extreme["xyz"], float), 6).tolist())
    results = {}
    for solver in ("lp", "mcf"):
        base_det, base_link, _ = assignment(dets, solver, model)
        det, link, theta = assignment(polluted, solver, model)
        assert np.abs(theta).max() <= 1e4       # saturated features: bounded theta
        assert det - {row_key} == base_det, solver
        assert link == base_link, solver        # the outlier is isolated: it has no link
        results[solver] = (det, link)
    assert results["lp"] == results["mcf"]


def test_theta_beyond_the_limit_is_clipped_not_scaled():
    """One theta of 1e15 in a hand-made window: the others keep their assignment."""
    from tracker.costs import Costs

    dets = scene(np.random.default_rng(3))
    graph = build_graph(dets, GraphConfig(max_gap=2))
    model = SpatialCostModel()
    costs = model.costs(graph)
    base = solve(graph, costs, "mcf").y
    theta_det = costs.theta_det.copy()
    theta_det[0] = 1e15
    huge = Costs(theta_det, costs.theta_link, costs.theta_new, costs.theta_end)
    for solver in ("lp", "mcf"):
        y = solve(graph, huge, solver).y
        assert y[0] == 1 and THETA_LIMIT < 1e15
        # Detection 0 was selected before too (or becomes a track of its own): every other
        # detection keeps its value.
        assert np.array_equal(y[1:graph.n_det], base[1:graph.n_det]), solver


@pytest.mark.parametrize("field, value, column", [
    ("score", "1e15", 6), ("x", "1e17", 10), ("z", "-600", 12), ("h", "31", 7),
    ("rotation_y", "400", 13),
])
def test_detections_outside_the_plausible_range_are_rejected(tmp_path, field, value, column):
    dets = scene(np.random.default_rng(0))
    path = tmp_path / "0000.txt"
    write_detections(path, dets)
    lines = path.read_text().splitlines()
    parts = lines[7].split(",")
    parts[column] = value
    lines[7] = ",".join(parts)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"0000.txt:8: field .*plausible range"):
        load_detections(path)


def test_an_outlier_row_through_the_command_is_one_message(kitti_root, tmp_path):
    dets = tmp_path / "dets"
    dets.mkdir()
    lines = (kitti_root / CAR_DETS / "0000.txt").read_text().splitlines()
    parts = lines[100].split(",")
    parts[6] = "1e15"
    lines.insert(101, ",".join(parts))
    (dets / "0000.txt").write_text("\n".join(lines) + "\n")
    out = run_cli("tracker.track", "--data", kitti_root, "--dets", dets, "--out", tmp_path / "r")
    assert_user_error(out, "0000.txt:102: field score", "|score| must be <= 10000")
    assert not (tmp_path / "r").exists()


# ------------------------------------------------------------- 2. detections need a score
def test_detections_without_a_score_column_name_the_format(tmp_path):
    dets = scene(np.random.default_rng(0))
    object_format = tmp_path / "object.txt"
    write_detections(object_format, dets, "kitti")
    lines = [" ".join(line.split()[:-1]) for line in object_format.read_text().splitlines()]
    object_format.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"object.txt:1: no score column: read as KITTI object "
                                        r"format .* got 16 fields"):
        load_detections(object_format)
    labels = tmp_path / "labels.txt"
    write_tracking_file(labels, dets.replace(track_id=np.arange(len(dets))), with_score=False)
    with pytest.raises(DataError, match=r"labels.txt:1: no score column: read as KITTI "
                                        r"tracking format .* got 17 fields"):
        load_detections(labels)


def test_a_label_folder_as_dets_is_refused(call, kitti_root, tmp_path):
    out = call("tracker.track", "--data", kitti_root, "--dets",
                  kitti_root / "training" / "label_02", "--seqs", "0000", "--out", tmp_path / "r")
    assert_user_error(out, "label_02/0000.txt:1: no score column", "tracking format")


# --------------------------------------------------------------- 3. integers are integers
LABEL = ("0 3 Car 0 1 -1.793451 296.744956 161.752147 455.226042 292.372804 2.000000 1.823255 "
         "4.433886 -4.552284 1.858523 13.410495 -2.115488")


@pytest.mark.parametrize("line, match", [
    ("0 9223372036854775808 " + LABEL[4:], r"field track_id: 9223372036854775808 is out of "),
    ("2.7 " + LABEL[2:], r"field frame: not an integer \('2.7'\)"),
    ("1e308 " + LABEL[2:], r"field frame: not an integer \('1e308'\)"),
    ("-1 " + LABEL[2:], r"field frame: -1 is out of range"),
    (LABEL.replace("Car 0 1", "Car 0 1.5"), r"field occluded: not an integer"),
])
def test_integer_fields_are_strict(tmp_path, line, match):
    path = tmp_path / "labels.txt"
    path.write_text(LABEL + "\n" + line + "\n")
    with pytest.raises(DataError, match=r"labels.txt:2: " + match):
        load_tracking_file(path)


def test_integral_decimals_and_big_ids_are_read_exactly(tmp_path):
    path = tmp_path / "labels.txt"
    path.write_text(LABEL + "\n" + "1.0 9007199254740993 " + LABEL[4:] + "\n")
    boxes = load_tracking_file(path)
    assert boxes.frame.tolist() == [0, 1]
    assert boxes.track_id.tolist() == [3, 2**53 + 1]           # no float rounding


def test_pointrcnn_type_id_must_be_an_integer(tmp_path):
    path = tmp_path / "0000.txt"
    good = "0,2,298.3,165.1,458.2,293.4,8.29,1.96,1.81,4.75,-4.57,1.84,13.53,-2.11,-1.78"
    path.write_text(good + "\n" + good.replace("0,2,", "0,2.5,", 1) + "\n")
    with pytest.raises(DataError, match=r"0000.txt:2: field type_id: not an integer"):
        load_detections(path)


# ------------------------------------------------------------------ 4. frame counts
def test_frame_count_order_seqmap_oxts_kitti_table_frame_files_detections(tmp_path,
                                                                          tiny_world):
    root = tmp_path / "data"
    dets = write_root(root, {"0000": 30}, seqmap=True)
    assert Sequence(root, "0000", dets).frame_count[0] == 30
    (root / "training" / "seqmap.txt").unlink()
    # No seqmap, no oxts: a KITTI train name uses the devkit's table (0000 has 154 frames).
    assert Sequence(root, "0000", dets).frame_count == (154, "the KITTI train split's frame "
                                                              "table")
    shutil.copytree(root / "training" / "calib", root / "training" / "calib_copy")
    (root / "training" / "calib" / "0000.txt").rename(root / "training" / "calib" / "0100.txt")
    shutil.copy(dets / "0000.txt", dets / "0100.txt")
    image_dir = root / "training" / "image_02" / "0100"
    image_dir.mkdir(parents=True)
    for f in range(25):
        (image_dir / f"{f:06d}.png").write_bytes(b"")
    (image_dir / "Thumbs.db").write_bytes(b"stray")         # a stray file adds no frame
    (image_dir / "000025.png.bak").write_bytes(b"stray")
    assert Sequence(root, "0100", dets).frame_count[0] == 25
    shutil.rmtree(image_dir)
    last = int(load_detections(dets / "0100.txt").frame.max())
    assert Sequence(root, "0100", dets).frame_count == (last + 1, f"the last frame of "
                                                                  f"{dets / '0100.txt'}")
    # The simulated world reuses KITTI names with 12 frames: counted from its own data.
    assert Sequence(tiny_world, "0000").num_frames == 12


def test_a_gap_in_the_frame_files_is_an_error(tmp_path):
    root = tmp_path / "data"
    write_calib_file(root / "training" / "calib" / "0100.txt")
    folder = root / "training" / "velodyne" / "0100"
    folder.mkdir(parents=True)
    for f in (0, 1, 3):
        (folder / f"{f:06d}.bin").write_bytes(b"")
    with pytest.raises(DataError, match=r"velodyne/0100: frame files are not numbered 0..2 "
                                        r"\(frame 000002 is missing"):
        _ = Sequence(root, "0100").frame_count


def test_a_label_frame_typo_is_an_error_not_ten_million_frames(call, kitti_root, tmp_path):
    root = tmp_path / "kitti"
    (root / "training" / "label_02").mkdir(parents=True)
    shutil.copytree(kitti_root / "training" / "calib", root / "training" / "calib")
    lines = (kitti_root / "training" / "label_02" / "0000.txt").read_text().splitlines()
    lines[40] = "10000000 " + lines[40].split(" ", 1)[1]
    (root / "training" / "label_02" / "0000.txt").write_text("\n".join(lines) + "\n")
    results = tmp_path / "results"
    results.mkdir()
    (results / "0000.txt").write_text("")
    out = call("tracker.evaluate", "--data", root, "--results", results, "--seqs", "0000")
    assert_user_error(out, "label_02/0000.txt:41: field frame: 10000000 is outside the "
                           "sequence (frames 0..153, the KITTI train split's frame table)")
    write_results(results / "0000.txt", BoxesCam.create(
        xyz_cam_m=[[1, 1, 10]], hwl_m=[[1, 1, 1]], rotation_y_rad=[0], frame=[154],
        track_id=[1], score=[1.0]))
    (root / "training" / "label_02" / "0000.txt").write_text(LABEL + "\n")
    out = call("tracker.evaluate", "--data", root, "--results", results, "--seqs", "0000")
    assert_user_error(out, "results/0000.txt:1: field frame: 154 is outside the sequence")


def test_an_empty_label_file_says_there_is_no_ground_truth(call, kitti_root, tmp_path):
    root = tmp_path / "kitti"
    (root / "training" / "label_02").mkdir(parents=True)
    shutil.copytree(kitti_root / "training" / "calib", root / "training" / "calib")
    (root / "training" / "label_02" / "0000.txt").write_text("")
    results = tmp_path / "results"
    results.mkdir()
    (results / "0000.txt").write_text("")
    out = call("tracker.evaluate", "--data", root, "--results", results, "--seqs", "0000")
    assert out.returncode == 0, out.stderr
    assert "note: no ground truth of class car" in out.stderr
    total = next(line for line in out.stdout.splitlines() if line.startswith("TOTAL"))
    assert total.split()[1] == "n/a" and "inf" not in out.stdout
    assert "155 frames" in out.stdout            # N + 1 of the frame table, not one frame


def test_tracking_never_reads_the_labels(call, tmp_path):
    root = tmp_path / "data"
    dets = write_root(root, {"0000": 20, "0001": 20})
    baseline = call("tracker.track", "--data", root, "--dets", dets, "--out", tmp_path / "a")
    assert baseline.returncode == 0, baseline.stderr
    labels = root / "training" / "label_02"
    labels.mkdir(parents=True)
    (labels / "0000.txt").write_bytes(b"\xff\xfe garbage that no reader accepts\n")
    (labels / "0001.txt").mkdir()                    # not even a file
    again = call("tracker.track", "--data", root, "--dets", dets, "--out", tmp_path / "b")
    assert again.returncode == 0, again.stderr
    for name in ("0000.txt", "0001.txt"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    # A test split has no labels at all.
    shutil.move(root / "training", root / "testing")
    test_split = call("tracker.track", "--data", root, "--dets", dets, "--out",
                         tmp_path / "c", "--split", "testing")
    assert test_split.returncode == 0, test_split.stderr


# ----------------------------------------------------- 5. every user mistake is one message
def encodings(text: str) -> dict[str, bytes]:
    return {"UTF-16": text.encode("utf-16"), "latin-1": ("é" + text).encode("latin-1"),
            "binary": bytes(range(256)) * 4}


@pytest.mark.parametrize("encoding", ["UTF-16", "latin-1", "binary"])
def test_non_utf8_input_names_the_file_for_every_reader(tmp_path, encoding):
    calib = tmp_path / "calib.txt"
    write_calib(calib, kitti_reference_calib())
    oxts = tmp_path / "oxts.txt"
    oxts.write_text(" ".join(["49.0", "8.4", "110"] + ["0"] * 27) + "\n")
    seqmap = tmp_path / "seqmap.txt"
    seqmap.write_text("0000 empty 000000 000010\n")
    readers = {"labels.txt": (load_tracking_file, LABEL + "\n"),
               "dets.txt": (load_detections, LABEL + " 0.5\n"),
               "calib.txt": (lambda p: __import__("tracker.calib").calib.load_calib(p),
                             calib.read_text()),
               "oxts.txt": (load_oxts, oxts.read_text()),
               "seqmap.txt": (load_seqmap, seqmap.read_text()),
               "model.json": (load_model, default_model_path("Car", learned=False).read_text())}
    for name, (reader, text) in readers.items():
        path = tmp_path / name
        path.write_bytes(encodings(text)[encoding])
        with pytest.raises(DataError, match=f"{path}") as info:
            reader(path)
        assert any(word in str(info.value) for word in ("UTF", "binary", "not a")), info.value


def test_unreadable_input_and_unwritable_output_are_one_message(call, tmp_path):
    root = tmp_path / "data"
    dets = write_root(root, {"0000": 10})
    (dets / "0000.txt").unlink()
    (dets / "0000.txt").mkdir()
    assert_user_error(call("tracker.track", "--data", root, "--dets", dets, "--out",
                              tmp_path / "r"), "0000.txt: is a folder")
    dets = write_root(tmp_path / "data2", {"0000": 10})
    a_file = tmp_path / "file"
    a_file.write_text("x")
    assert_user_error(call("tracker.track", "--data", tmp_path / "data2", "--dets", dets,
                              "--out", a_file), "exists and is not a folder")
    assert_user_error(call("tracker.track", "--data", tmp_path / "data2", "--dets", dets,
                              "--out", a_file / "sub"), "--out")
    assert a_file.read_text() == "x"


@pytest.mark.parametrize("args, snippet", [
    (["--window", "-1"], "--window must be >= 0"),
    (["--window", "10", "--overlap", "10"], "--overlap must be < --window"),
    (["--max-points", "-1"], "--max-points must be >= 1"),
    (["--serve", "--port", "99999"], "--port must be in 0..65535"),
    (["--serve", "--bind", "not-an-address"], "--bind 'not-an-address': not an IP address"),
    (["--serve", "--bind", "192.0.2.1"], "cannot listen there"),
    (["--save", "x.partial.rrd"], "kept for interrupted recordings"),
])
def test_replay_options_are_checked_before_any_work(call, tmp_path, args, snippet):
    out = call("workbench.replay", "--data", tmp_path / "nowhere", "--seq", "0000", *args)
    assert_user_error(out, snippet)
    assert "serving" not in out.stdout


def test_replay_refuses_a_port_in_use_before_saying_it_serves(call, tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        out = call("workbench.replay", "--data", tmp_path, "--seq", "0000", "--serve",
                      "--port", port)
    assert_user_error(out, f"--port {port}: already in use on 127.0.0.1")
    assert "serving" not in out.stdout


@pytest.mark.parametrize("content, snippet", [
    ("[1, 2]", "expected an object"),
    ('{"cost_model": {}, "tracker": {"graph": null}}', "graph settings must be an object"),
    ('{"cost_model": {}, "tracker": {"window": 10.5}}', "window must be an integer"),
    ('{"cost_model": {}, "tracker": {"solver": "bogus"}}', "solver must be one of lp, mcf"),
    ('{"cost_model": {}, "tracker": {"velocity_span": -2}}', "velocity_span must be >= 1"),
    ('{"cost_model": {}, "tracker": {"windw": 10}}', "unknown setting(s) windw"),
    ('{"cost_model": {"det_weights": "abc"}}', "det_weights must be a list"),
    ('{"cost_model": {"det_bias": "x"}}', "det_bias must be a finite number"),
    ("{not json", "not JSON"),
])
def test_a_model_file_of_the_wrong_shape_is_one_message(call, tmp_path, content, snippet):
    model = tmp_path / "model.json"
    model.write_text(content)
    dets = write_root(tmp_path / "data", {"0000": 10})
    out = call("tracker.track", "--data", tmp_path / "data", "--dets", dets, "--out",
                  tmp_path / "r", "--model", model)
    assert_user_error(out, str(model), snippet)


def test_a_singular_calibration_is_one_message(tmp_path):
    from tracker.calib import load_calib

    path = tmp_path / "calib.txt"
    write_calib(path, kitti_reference_calib())
    text = path.read_text().splitlines()
    text[4] = "R_rect " + " ".join(["0"] * 9)
    path.write_text("\n".join(text) + "\n")
    with pytest.raises(DataError, match=r"calib.txt:5: field R0_rect: not a rotation"):
        load_calib(path)


@pytest.mark.parametrize("row, column, value, snippet", [
    (3, 0, "nan", "field lat: NaN or infinite"),
    (3, 1, "inf", "field lon: NaN or infinite"),
    (3, 0, "91", "field lat: latitude beyond"),
    (3, 0, "1e308", "field lat: latitude beyond"),
    (3, 1, "8.41", "the position jumps"),         # a one-line GPS glitch of ~700 m
])
def test_oxts_glitches_name_the_line(tmp_path, row, column, value, snippet):
    rows = [["49.0", f"{8.4 + 1e-6 * i:.7f}", "110"] + ["0"] * 27 for i in range(6)]
    rows[row][column] = value
    path = tmp_path / "oxts.txt"
    path.write_text("".join(" ".join(r) + "\n" for r in rows))
    with pytest.raises(DataError, match=f"oxts.txt:{row + 1}: .*{snippet}"):
        load_oxts(path)


def test_exit_codes_internal_error_one_line_traceback_only_with_debug(call, capsys):
    import argparse

    def broken(_args):
        raise RuntimeError("a bug")

    assert run_command(argparse.ArgumentParser(), broken, []) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "internal error: RuntimeError: a bug" in err
    with pytest.raises(RuntimeError):
        run_command(argparse.ArgumentParser(), broken, ["--debug"])
    generate = call("workbench.generate", "--out", "/nonexistent-dir/x", "--seqs", "0")
    assert_user_error(generate, "--seqs")


# ------------------------------------------------------------ 6. outputs are whole or absent
def test_track_refuses_a_non_empty_out_and_overwrite_replaces_it_whole(call, tmp_path):
    root = tmp_path / "data"
    dets = write_root(root, {"0000": 15, "0002": 15})
    out = tmp_path / "results"
    first = call("tracker.track", "--data", root, "--dets", dets, "--out", out)
    assert first.returncode == 0, first.stderr
    assert_user_error(call("tracker.track", "--data", root, "--dets", dets, "--out", out,
                              "--seqs", "0000"), "earlier output", "--overwrite")
    again = call("tracker.track", "--data", root, "--dets", dets, "--out", out,
                    "--seqs", "0000", "--overwrite")
    assert again.returncode == 0, again.stderr
    assert listing(out) == ["0000.txt", "config.json"]  # no stale 0002
    manifest = json.loads((out / "config.json").read_text())
    assert manifest["result_files"] == ["0000.txt"] and manifest["sequences"] == ["0000"]
    assert manifest["frames"]["0000"]["num_frames"] == 15
    foreign = tmp_path / "photos"
    foreign.mkdir()
    (foreign / "holiday.jpg").write_text("precious")
    assert_user_error(call("tracker.track", "--data", root, "--dets", dets, "--out", foreign,
                              "--overwrite"), "not an output of this project's commands")
    assert (foreign / "holiday.jpg").read_text() == "precious"


def test_evaluate_warns_about_result_files_the_manifest_does_not_list(call, tmp_path):
    root = tmp_path / "data"
    dets = write_root(root, {"0000": 15, "0002": 15}, labels=True)
    out = tmp_path / "results"
    assert call("tracker.track", "--data", root, "--dets", dets, "--out", out, "--seqs",
                   "0000").returncode == 0
    shutil.copy(out / "0000.txt", out / "0002.txt")      # a stale file from another run
    ev = call("tracker.evaluate", "--data", root, "--results", out)
    assert ev.returncode == 0, ev.stderr
    assert f"warning: {out / '0002.txt'} is not listed in {out / 'config.json'}" in ev.stderr
    assert "0000.txt is not listed" not in ev.stderr


def wait_for(condition, timeout: float = 60.0, what: str = "") -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


@pytest.mark.slow
def test_ctrl_c_during_track_leaves_the_old_results_untouched(tmp_path):
    root = tmp_path / "data"
    dets = write_root(root, {f"{i:04d}": 300 for i in range(12)})
    out = tmp_path / "results"
    out.mkdir()
    (out / "config.json").write_text('{"result_files": ["0000.txt"]}\n')
    (out / "0000.txt").write_text("old\n")
    write_stamp(out, "python -m tracker.track")
    proc = start_cli("tracker.track", "--data", root, "--dets", dets, "--out", out,
                     "--overwrite")
    tmp = tmp_path / f".results.tmp-{proc.pid}"
    wait_for(lambda: tmp.is_dir() and any(tmp.glob("*.txt")) or proc.poll() is not None,
             what="the first result file")
    assert proc.poll() is None, "the run ended before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert err.strip().splitlines()[-1] == "interrupted"
    assert listing(out) == ["0000.txt", "config.json"]
    assert (out / "0000.txt").read_text() == "old\n"
    assert not tmp.exists()


@pytest.mark.slow
def test_two_runs_on_one_out_leave_one_whole_result(tmp_path):
    root = tmp_path / "data"
    dets = write_root(root, {f"{i:04d}": 60 for i in range(4)})
    out = tmp_path / "results"
    runs = [start_cli("tracker.track", "--data", root, "--dets", dets, "--out", out,
                      "--overwrite", *seqs) for seqs in ([], ["--seqs", "0001,0003"])]
    codes = [run.wait(timeout=120) for run in runs]
    assert 0 in codes and set(codes) <= {0, 2}, codes
    manifest = json.loads((out / "config.json").read_text())
    assert listing(out) == sorted([*manifest["result_files"], "config.json"])
    fresh = tmp_path / "fresh"
    seqs = ["--seqs", ",".join(manifest["sequences"])]
    assert run_cli("tracker.track", "--data", root, "--dets", dets, "--out", fresh,
                   *seqs).returncode == 0
    for name in manifest["result_files"]:
        assert (out / name).read_bytes() == (fresh / name).read_bytes()
    assert not list(tmp_path.glob(".results.*"))


@pytest.mark.slow
def test_replay_failure_and_interrupt_never_leave_a_partial_file_at_save(kitti_root,
                                                                        tiny_world, tmp_path):
    from rerun.chunk import RrdReader

    # A bad PNG at frame 5: one message, nothing at --save, the old recording kept.
    world = tmp_path / "world"
    shutil.copytree(tiny_world, world)
    (world / "training" / "image_02" / "0000" / "000005.png").write_bytes(b"not a png")
    save = tmp_path / "rec" / "0000.rrd"
    save.parent.mkdir()
    save.write_bytes(b"RRF2 the previous recording")
    out = run_cli("workbench.replay", "--data", world, "--seq", "0000", "--save", save)
    assert_user_error(out, "000005.png")
    assert save.read_bytes() == b"RRF2 the previous recording"
    assert sorted(p.name for p in save.parent.iterdir()) == ["0000.rrd"]

    # Ctrl-C mid-replay: what was logged is kept as 0020.partial.rrd, and it says so.
    save = tmp_path / "rec" / "0020.rrd"
    proc = start_cli("workbench.replay", "--data", kitti_root, "--seq", "0020", "--save", save)
    tmp = save.with_name(f".0020.tmp-{proc.pid}.rrd")
    progress: list[str] = []             # stderr, read as it comes (the progress bar)
    reader = threading.Thread(target=lambda: progress.extend(iter(
        lambda: proc.stderr.read(1), "")), daemon=True)
    reader.start()

    def frames_logged() -> int:
        done = re.findall(r"(\d+)/837", "".join(progress))
        return int(done[-1]) if done else 0

    wait_for(lambda: (tmp.is_file() and frames_logged() >= 50) or proc.poll() is not None,
             what="a recording under way")
    assert proc.poll() is None, "the replay ended before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=60)
    reader.join(timeout=10)
    err = "".join(progress)
    assert proc.returncode == 130 and "Traceback" not in err, err
    partial = save.with_name("0020.partial.rrd")
    assert f"kept them in {partial}" in err
    assert not save.exists() and not tmp.exists()
    store = RrdReader(partial).store()                  # a complete, decodable recording
    assert "/world/ego/tracks" in store.schema().entity_paths()


@pytest.mark.slow
def test_two_replays_with_one_save_leave_a_decodable_recording(kitti_root, tmp_path):
    from rerun.chunk import RrdReader

    save = tmp_path / "same.rrd"
    runs = [start_cli("workbench.replay", "--data", kitti_root, "--seq", "0000", "--frames",
                      frames, "--save", save) for frames in ("0:30", "10:40")]
    assert [run.wait(timeout=120) for run in runs] == [0, 0]
    assert "/world/ego/tracks" in RrdReader(save).store().schema().entity_paths()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["same.rrd"]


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


# --------------------------------------------------------- 7. interrupts and concurrency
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


# ---------------------------------------------------------------------- 8. names
def test_sequence_names_are_checked_by_every_command(call, tmp_path):
    root = tmp_path / "data"
    dets = write_root(root, {"0000": 10, "0002": 10})
    (tmp_path / "x.txt").write_text("outside\n")
    out = tmp_path / "results"
    for module, extra in (("tracker.track", ["--dets", dets, "--out", out]),
                          ("tracker.evaluate", ["--results", out]),
                          ("tracker.fit", ["--dets", dets, "--out", tmp_path / "m.json"])):
        assert_user_error(call(module, "--data", root, *extra, "--seqs", "../x"),
                          "--seqs: sequence name '../x'")
    assert (tmp_path / "x.txt").read_text() == "outside\n"
    assert_user_error(call("workbench.replay", "--data", root, "--seq", "../x"),
                      "--seq: sequence name '../x'")
    ok = call("tracker.track", "--data", root, "--dets", dets, "--out", out,
                 "--seqs", "0000, 0002", "--cls", "car")
    assert ok.returncode == 0, ok.stderr
    assert listing(out) == ["0000.txt", "0002.txt", "config.json"]


def test_cls_is_case_insensitive_in_the_replay(call, kitti_root, tmp_path):
    from tests.workbench.rrd import column

    saves = {}
    for cls in ("car", "CAR", "Car"):
        saves[cls] = tmp_path / f"{cls}.rrd"
        out = call("workbench.replay", "--data", kitti_root, "--seq", "0003", "--frames",
                      "0:20", "--cls", cls, "--save", saves[cls])
        assert out.returncode == 0, out.stderr
    ids = {cls: [list(v) for _, v in column(path, "/world/ego/tracks", "track_id")]
           for cls, path in saves.items()}
    assert ids["car"] == ids["CAR"] == ids["Car"] and any(ids["Car"])


# ---------------------------------------------------------------- 9. empty supervision
def test_fit_refuses_sequences_without_labels(call, tmp_path):
    root = tmp_path / "data"
    dets = write_root(root, {"0000": 20, "0002": 20}, labels=True)
    (root / "training" / "label_02" / "0002.txt").unlink()
    args = ["--data", root, "--dets", dets, "--out", tmp_path / "m.json", "--quick"]
    assert_user_error(call("tracker.fit", *args, "--seqs", "0002"),
                      "label_02/0002.txt: label file not found", "no ground truth")
    (root / "training" / "label_02" / "0002.txt").write_text("")
    assert_user_error(call("tracker.fit", *args, "--seqs", "0000,0002"),
                      "label_02/0002.txt: no labels")
    ped = call("tracker.fit", *args, "--seqs", "0000", "--cls", "pedestrian")
    assert_user_error(ped, "no Pedestrian labels in sequence(s) 0000")
    assert not (tmp_path / "m.json").exists()


# ---------------------------------------------------------------------- 10. memory
def test_long_sequences_default_to_windows():
    config = TrackerConfig(window=0, overlap=10)
    assert effective_window(config, 1059) == (0, 10)              # every KITTI sequence
    assert effective_window(config, 20_000) == (LONG_SEQUENCE_WINDOW, 10)
    assert effective_window(TrackerConfig(window=50, overlap=5), 20_000) == (50, 5)


@pytest.mark.slow
def test_tracker_working_memory_does_not_grow_with_the_sequence():
    """Peak traced memory of one tracking call minus its input and output arrays, at one
    detection density, for 2100 and 6300 frames (both windowed): flat. (Keeping the window
    records instead, it doubles: measured 12 -> 19 -> 38 MB for 2100, 4200, 8400 frames.)"""
    import tracemalloc

    model, config = load_model(default_model_path("Car"))

    def long_scene(n_frames: int) -> BoxesCam:
        rng = np.random.default_rng(0)
        chunks = [scene(rng, n_frames=100, n_objects=3, n_false=1)
                  for _ in range(n_frames // 100)]
        return BoxesCam.concatenate([c.replace(frame=c.frame + 100 * k)
                                     for k, c in enumerate(chunks)])

    Tracker(model, config).track_detections(long_scene(2100), 2100)   # one-time imports
    working = {}
    for n_frames in (2100, 6300):
        dets = long_scene(n_frames)
        tracker = Tracker(model, config, reduced_costs=False, keep_records=False)
        tracemalloc.start()
        tracks = tracker.track_detections(dets, n_frames).tracks
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        row_bytes = sum(getattr(dets, f).nbytes for f in dets.__dataclass_fields__) / len(dets)
        working[n_frames] = peak - row_bytes * (len(dets) + len(tracks))
    assert working[6300] < 1.3 * working[2100], working


# ---------------------------------------------------------------------- 11. fuzzing
def fuzz_sources(kitti_root_or_none: Path | None, tmp: Path) -> dict[str, tuple]:
    """Reader -> (a reader, a real file's first lines), for the sample and the KITTI split."""
    from tracker.calib import load_calib
    from workbench.sim.sample_data import default_root, is_complete

    sources: dict[str, tuple] = {}
    sample = default_root()
    if is_complete(sample):
        t = sample / "training"
        sources.update({
            "sample labels": (load_tracking_file, t / "label_02" / "0000.txt"),
            "sample oxts": (load_oxts, t / "oxts" / "0000.txt"),
            "sample calib": (load_calib, t / "calib" / "0000.txt"),
            "sample pointrcnn": (load_detections, sample / "detections/sim/Car/0000.txt"),
            "sample object format": (load_detections,
                                     sample / "detections/sim_kitti/Car/0000.txt"),
        })
    if kitti_root_or_none is not None:
        t = kitti_root_or_none / "training"
        sources.update({
            "kitti labels": (load_tracking_file, t / "label_02" / "0011.txt"),
            "kitti calib": (load_calib, t / "calib" / "0011.txt"),
            "kitti pointrcnn": (load_detections, kitti_root_or_none / CAR_DETS / "0011.txt"),
        })
        results = tmp / "results.txt"
        labels = load_tracking_file(t / "label_02" / "0011.txt")
        write_results(results, labels[labels.track_id >= 0][:60])
        sources["results"] = (load_tracking_file, results)
    seqmap = tmp / "seqmap.txt"
    write_seqmap(seqmap, {"0000": 154, "0002": 233, "0011": 373})
    sources["seqmap"] = (load_seqmap, seqmap)
    sources["model"] = (load_model, default_model_path("Car"))
    return sources


MUTATIONS = st.lists(st.tuples(st.sampled_from(["flip", "truncate", "duplicate", "delete",
                                                "swap", "insert"]),
                               st.integers(0, 2**31), st.integers(0, 255)),
                     min_size=1, max_size=4)


def mutate(data: bytes, ops: list[tuple[str, int, int]]) -> bytes:
    for op, where, byte in ops:
        lines = data.split(b"\n")
        if op == "flip" and data:
            i = where % len(data)
            data = data[:i] + bytes([data[i] ^ (1 + byte % 255)]) + data[i + 1:]
        elif op == "truncate":
            data = data[:where % (len(data) + 1)]
        elif op == "insert":
            i = where % (len(data) + 1)
            data = data[:i] + bytes([byte]) + data[i:]
        elif op == "duplicate" and lines:
            i = where % len(lines)
            data = b"\n".join(lines[:i + 1] + lines[i:])
        elif op == "delete" and lines:
            i = where % len(lines)
            data = b"\n".join(lines[:i] + lines[i + 1:])
        elif op == "swap" and lines:
            i = where % len(lines)
            sep = b"," if b"," in lines[i] else b" "
            fields = lines[i].split(sep)
            if len(fields) > 1:
                a, b = where % len(fields), byte % len(fields)
                fields[a], fields[b] = fields[b], fields[a]
                lines[i] = sep.join(fields)
            data = b"\n".join(lines)
    return data


@pytest.fixture(scope="module")
def fuzz_inputs(tmp_path_factory, request) -> dict[str, tuple]:
    from tests.conftest import SHARED_KITTI

    tmp = tmp_path_factory.mktemp("fuzz")
    kitti = SHARED_KITTI if (SHARED_KITTI / "training" / "label_02").is_dir() else None
    inputs = {}
    for name, (reader, path) in fuzz_sources(kitti, tmp).items():
        head = b"\n".join(path.read_bytes().split(b"\n")[:40]) + b"\n"
        inputs[name] = (reader, head)
    return inputs


@settings(max_examples=300, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(which=st.integers(0, 100), ops=MUTATIONS)
def test_mutated_real_files_parse_or_raise_a_data_error_naming_the_file(fuzz_inputs, tmp_path,
                                                                        which, ops):
    names = sorted(fuzz_inputs)
    name = names[which % len(names)]
    reader, original = fuzz_inputs[name]
    path = tmp_path / f"fuzzed-{name.replace(' ', '_')}.txt"
    path.write_bytes(mutate(original, ops))
    try:
        reader(path)
    except DataError as exc:
        assert str(path) in str(exc), (name, str(exc))
