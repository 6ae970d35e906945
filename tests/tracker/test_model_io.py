"""Model files: every setting has a range, archives are checked before they are unpacked,
pickles are never loaded, and each refusal is one line naming the file (exit 2)."""

from __future__ import annotations

import io
import json
import pickle
import time
import zipfile
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import pytest

from tests.commands import assert_user_error, run_cli
from tests.synthetic import write_root
from tracker.config import TrackerConfig
from tracker.costs import SpatialCostModel
from tracker.costs.learned import HEADER, MAX_WEIGHT_BYTES, write_learned_file
from tracker.errors import ConfigError, DataError
from tracker.graph import GraphConfig
from tracker.model_io import load_model
from tracker.nets import NetConfig
from tracker.textfile import MAX_JSON_DEPTH

REPO = Path(__file__).resolve().parents[2]
MODELS = REPO / "tracker" / "models"
SHIPPED = sorted(MODELS.glob("*.json")) + sorted(MODELS.glob("*.npz"))


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> tuple[Path, Path]:
    """A detection-only dataset of one 10-frame sequence: (root, detections folder)."""
    root = tmp_path_factory.mktemp("world")
    return root, write_root(root, {"0000": 10})


def track_with(world, tmp_path, model: Path):
    root, dets = world
    return run_cli("tracker.track", "--data", root, "--dets", dets, "--out", tmp_path / "out",
                   "--model", model)


def shipped_spatial() -> dict:
    return json.loads((MODELS / "spatial_car.json").read_text())


# ------------------------------------------------------------------------------ ranges
def numeric_fields(cls) -> list[str]:
    return [f.name for f in fields(cls) if f.type in ("int", "float")]


@pytest.mark.parametrize("cls", [TrackerConfig, GraphConfig, NetConfig])
def test_every_numeric_setting_has_a_range(cls):
    """Any int or float field added later without a range fails here: a huge or a hugely
    negative value of each is refused, naming the field."""
    assert numeric_fields(cls), cls
    for name in numeric_fields(cls):
        default = getattr(cls(), name)
        for value in (10**12, -(10**12)):
            value = type(default)(value)
            with pytest.raises(ConfigError, match=name):
                cls(**{name: value})


def test_every_spatial_model_scalar_and_weight_has_a_range():
    model = SpatialCostModel()
    for name in ("det_bias", "det_offset", "link_bias", "link_offset", "link_scale",
                 "gap_penalty", "new_end_cost"):
        for value in (1e12, -1e12):
            with pytest.raises(ConfigError, match=name):
                replace(model, **{name: value})
    for name in ("det_weights", "link_weights"):
        values = list(getattr(model, name))
        values[-1] = 1e12
        with pytest.raises(ConfigError, match=rf"{name}\[{len(values) - 1}\]"):
            replace(model, **{name: tuple(values)})


def test_the_shipped_models_lie_inside_every_range():
    for path in SHIPPED:
        model, config = load_model(path)            # re-checks every range
        assert config is not None, path


@pytest.mark.parametrize("section, key, value, snippet", [
    ("postprocess", "extend_start_frames", 1_000_000,
     "postprocess.extend_start_frames must be <= 20"),
    ("postprocess", "smooth_frames", 500, "postprocess.smooth_frames must be <= 20"),
    ("postprocess", "min_track_length", 10**6, "postprocess.min_track_length must be <= 100"),
    ("postprocess", "interpolate_max_gap", 10**6,
     "postprocess.interpolate_max_gap must be <= 100"),
    ("postprocess", "min_track_score", 1e300, "postprocess.min_track_score must be <= 10000"),
    ("tracker", "min_score", -1e9, "min_score must be >= -10000"),
    ("tracker", "window", 10**7, "window must be <= 2000"),
    ("tracker", "cls", "Truck", "cls must be a tracked class"),
    ("graph", "max_gap", 10**4, "graph.max_gap must be <= 100"),
    ("graph", "max_speed_mps", 1e9, "graph.max_speed_mps must be <= 150"),
    ("cost_model", "new_end_cost", -5.0, "new_end_cost must be >= 0"),
    ("cost_model", "link_scale", 1e9, "link_scale must be <= 1000"),
])
def test_a_model_file_setting_out_of_range_is_one_line_exit_2(world, tmp_path, section, key,
                                                               value, snippet):
    data = shipped_spatial()
    target = data["tracker"][section] if section in ("graph", "postprocess") else data[section]
    target[key] = value
    model = tmp_path / "model.json"
    model.write_text(json.dumps(data))
    assert_user_error(track_with(world, tmp_path, model), str(model), snippet)
    assert not (tmp_path / "out").exists()


# ----------------------------------------------------------------------------- JSON
@pytest.mark.parametrize("depth", [MAX_JSON_DEPTH + 1, 100_000])
def test_deeply_nested_model_json_is_refused(world, tmp_path, depth):
    model = tmp_path / "nested.json"
    model.write_text('{"cost_model": ' + "[" * depth + "]" * depth + "}")
    line = assert_user_error(track_with(world, tmp_path, model), str(model), "nested")
    assert "RecursionError" not in line
    with pytest.raises(DataError, match="nested"):
        load_model(model)


def test_a_model_at_the_nesting_limit_is_still_read(tmp_path):
    data = shipped_spatial()
    deep: dict = {}
    node = deep
    for _ in range(MAX_JSON_DEPTH - 2):             # the file's object and "notes" add two
        node["x"] = {}
        node = node["x"]
    data["notes"] = deep
    model = tmp_path / "deep_notes.json"
    model.write_text(json.dumps(data))
    load_model(model)


# ---------------------------------------------------------------------- learned files
def geometry_state() -> tuple[NetConfig, dict[str, np.ndarray]]:
    from tracker.nets.numpy_net import state_shapes

    config = NetConfig(branches=("geometry",), hidden=8)
    rng = np.random.default_rng(0)
    state = {name: rng.normal(size=shape).astype(np.float32)
             for name, shape in state_shapes(config).items()}
    return config, state


def test_a_written_learned_file_reads_back(tmp_path):
    config, state = geometry_state()
    path = tmp_path / "model.npz"
    write_learned_file(path, config, state, TrackerConfig().to_dict(), {"note": 1})
    model, tracker = load_model(path)
    assert tracker == TrackerConfig() and model.notes == {"note": 1}


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nan_or_infinite_weights_are_refused(world, tmp_path, bad):
    config, state = geometry_state()
    name = "match.geometry.hidden.weight"
    state[name][2, 3] = bad
    path = tmp_path / "model.npz"
    write_learned_file(path, config, state, None)
    assert_user_error(track_with(world, tmp_path, path), str(path),
                      f"array {name!r} holds NaN or infinite weights")


def bomb(path: Path, shape: tuple[int, ...], data_bytes: int) -> Path:
    """A valid model file plus one deflated member whose .npy header declares ``shape``
    float32, followed by ``data_bytes`` zero bytes (compressed to almost nothing)."""
    config, state = geometry_state()
    write_learned_file(path, config, state, None)
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f4", "fortran_order": False,
                                                  "shape": shape})
    with zipfile.ZipFile(path, "a", zipfile.ZIP_DEFLATED) as archive:
        with archive.open("bomb.npy", "w", force_zip64=True) as member:
            member.write(header.getvalue())
            zeros = bytes(1 << 20)
            for _ in range(data_bytes >> 20):
                member.write(zeros)
    return path


def test_absurd_declared_shapes_are_refused_from_the_headers_unread(world, tmp_path):
    """The member declares 1.6 GB and holds 64 MB of zeros (a 64 kB download): refused from
    its .npy header alone, fast, before a byte of the data is decompressed."""
    path = bomb(tmp_path / "bomb.npz", (400_000_000,), 64 << 20)
    assert path.stat().st_size < 1 << 20
    started = time.perf_counter()
    with pytest.raises(DataError, match=r"array 'bomb' declares shape \(400000000,\) float32"):
        load_model(path)
    assert time.perf_counter() - started < 0.5      # unpacking 64 MB takes longer
    assert_user_error(track_with(world, tmp_path, path), str(path), "declares shape",
                      f"{MAX_WEIGHT_BYTES // 2**20} MB")


def test_an_absurd_header_or_too_many_members_are_refused(tmp_path):
    config, state = geometry_state()
    path = tmp_path / "header.npz"
    write_learned_file(path, config, state, None)
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<U100000000",
                                                  "fortran_order": False, "shape": ()})
    with zipfile.ZipFile(path, "w") as archive:          # only the header member
        archive.writestr(f"{HEADER}.npy", header.getvalue())
    with pytest.raises(DataError, match="the '__model__' header declares 400,000,000 bytes"):
        load_model(path)
    many = tmp_path / "many.npz"
    write_learned_file(many, config, {**state, **{f"x{i}": np.zeros(1, np.float32)
                                                  for i in range(1000)}}, None)
    with pytest.raises(DataError, match=f"{len(state) + 1001} arrays in the archive"):
        load_model(many)


def test_a_deeply_nested_header_is_refused(tmp_path):
    config, state = geometry_state()
    path = tmp_path / "model.npz"
    write_learned_file(path, config, state, None)
    text = '{"notes": ' + "[" * 5000 + "]" * 5000 + "}"       # beyond the parser's limit
    with zipfile.ZipFile(path, "w") as archive:
        with archive.open(f"{HEADER}.npy", "w") as member:
            np.lib.format.write_array(member, np.array(text))
    with pytest.raises(DataError, match="model.npz: JSON in the '__model__' header nested"):
        load_model(path)


def test_an_absurd_architecture_in_the_header_is_refused(tmp_path):
    config, state = geometry_state()
    path = tmp_path / "model.npz"
    write_learned_file(path, config, state, None)
    with zipfile.ZipFile(path) as archive:
        members = {n: archive.read(n) for n in archive.namelist()}
    header = json.loads(str(np.load(io.BytesIO(members[f"{HEADER}.npy"]))[()]))
    header["net_config"]["hidden"] = 10**9
    buffer = io.BytesIO()
    np.lib.format.write_array(buffer, np.array(json.dumps(header)))
    members[f"{HEADER}.npy"] = buffer.getvalue()
    with zipfile.ZipFile(path, "w") as archive:
        for name, data in members.items():
            archive.writestr(name, data)
    with pytest.raises(DataError, match="invalid net_config .*hidden must be <= 4096"):
        load_model(path)


# ----------------------------------------------------------------------------- pickles
def test_a_torch_file_is_not_a_model_file_in_one_line(world, tmp_path):
    torch = pytest.importorskip("torch")
    path = tmp_path / "model.pt"
    torch.save({"format": "mot-workbench/learned-cost-model", "version": 1,
                "state_dict": {"w": torch.zeros(3)}}, path)
    proc = track_with(world, tmp_path, path)
    assert_user_error(proc, str(path), "not a model file: a torch / pickle archive")
    assert "weights_only" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_a_plain_pickle_is_not_a_model_file(world, tmp_path):
    path = tmp_path / "model.pkl"
    path.write_bytes(pickle.dumps({"weights": [1.0, 2.0]}))
    assert_user_error(track_with(world, tmp_path, path), str(path),
                      "not a model file: a pickle, which is never loaded")


def test_the_convert_option_is_gone(tmp_path):
    proc = run_cli("tracker.train", "--data", tmp_path, "--dets", tmp_path, "--out",
                   tmp_path / "run", "--convert", "a.pt", "b.npz")
    assert proc.returncode == 2 and "unrecognized arguments: --convert" in proc.stderr


def test_json_depth_counts_containers_only():
    from tracker.textfile import json_depth

    assert json_depth(3) == 0 and json_depth([]) == 1 and json_depth({"a": [1, {"b": []}]}) == 4
    assert json_depth([[0]] * 3) == 2 and json_depth({"a": "[[[[["}) == 1


def test_a_training_run_folder_as_model_names_its_model_file(world, tmp_path):
    config, state = geometry_state()
    run = tmp_path / "run"
    write_learned_file(run / "model.npz", config, state, None)
    assert_user_error(track_with(world, tmp_path, run),
                      f"{run}: a folder, expected a model file (a training run? its model is "
                      f"{run / 'model.npz'})")


# ------------------------------------------- a model file of the wrong shape, through the command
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
