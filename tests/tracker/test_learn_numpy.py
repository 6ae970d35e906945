"""The numpy backend of the learned model equals the torch networks; the .npz model file.

The oracle is the torch forward of :class:`TrackingNet` (the definition training uses): random
nets of every torch-free branch combination, with weights at a trained scale (the paper's 1e-3
initialisation would make every theta nearly 0), on random windows with and without ego motion,
and the shipped model on a real KITTI sequence.
"""

from __future__ import annotations

import itertools
import zipfile
from dataclasses import replace

import numpy as np
import pytest
import torch

import tracker.nets.numpy_net as numpy_net
from tests.tracker.test_learn_nets import P2, scene
from tracker.costs import CostContext, CostModel, SequenceSensors
from tracker.costs.learned import (
    FILE_FORMAT,
    LearnedCostModel,
    load_learned_model,
    save_learned_model,
    write_learned_file,
)
from tracker.errors import DataError
from tracker.features import link_features
from tracker.graph import GraphConfig, build_graph
from tracker.model_io import default_model_path, load_model
from tracker.nets import (
    TORCH_FREE_BRANCHES,
    NetConfig,
    NumpyTrackingNet,
    TorchDetections,
    TorchLinks,
    TrackingNet,
    detection_inputs,
    link_inputs,
    state_shapes,
)
from tracker.nets.numpy_net import bag_sum

COMBINATIONS = [c for k in range(len(TORCH_FREE_BRANCHES) + 1)
                for c in itertools.combinations(TORCH_FREE_BRANCHES, k)]
TOLERANCE = 1e-5                # max abs difference, relative to the scale of theta
#: (branches, grid_pair): every combination with the paper's pairing, and those with a grid
#: branch also with ``difference`` (one shared table per grid).
CASES = [(c, "concat") for c in COMBINATIONS] + \
    [(c, "difference") for c in COMBINATIONS if {"bev", "frontal"} & set(c)]


def case_id(case) -> str:
    branches, pair = case
    return ("+".join(branches) or "none") + ("" if pair == "concat" else "-difference")


pytestmark = pytest.mark.usefixtures("one_torch_thread")


#: Rows per MLP block in these tests: small enough that a window spans several.
TEST_BLOCK = 512


@pytest.fixture(autouse=True)
def small_row_blocks(monkeypatch):
    monkeypatch.setattr(numpy_net, "ROW_BLOCK", TEST_BLOCK)


def window(seed: int, ego_motion: bool):
    """A random window (graph, detection inputs, link inputs) with P2; with ``ego_motion``
    the camera moves, so the links carry the earlier boxes' cells in the later frames, and the
    window is larger (over 512 links: several of the MLPs' row blocks)."""
    n_frames, per_frame = (6, 30) if ego_motion else (5, 4)
    boxes = scene(seed, n_frames=n_frames, per_frame=per_frame)
    poses = None
    if ego_motion:
        rng = np.random.default_rng(seed)
        poses = np.tile(np.eye(4), (n_frames, 1, 1))
        poses[:, 0, 3] = np.cumsum(rng.uniform(-0.3, 0.3, n_frames))
        poses[:, 2, 3] = np.cumsum(rng.uniform(0.5, 1.5, n_frames))
    graph = build_graph(boxes, GraphConfig(max_gap=2), poses)
    dets = detection_inputs(graph.detections, SequenceSensors(P2=P2), None)
    links = link_inputs(graph, link_features(graph), poses)
    assert (links.bev_src is not None) == ego_motion and len(links) > 0
    assert not ego_motion or len(links) > 2 * TEST_BLOCK
    return graph, dets, links


def random_net(branches: tuple[str, ...], seed: int, dets, links, grid_pair: str = "concat",
               det_grids: bool = True) -> TrackingNet:
    """A net with weights of a trained net's scale: unit-variance layers, biases that switch
    some ReLUs on and some off, the standardisation fitted to the window's features."""
    g = torch.Generator().manual_seed(seed)
    net = TrackingNet(NetConfig(branches=branches, hidden=16, grid_hidden=8,
                                grid_pair=grid_pair, det_grids=det_grids), g)
    with torch.no_grad():
        for name, p in net.named_parameters():
            if p.dim() == 2 and "table" not in name and "_src" not in name \
                    and "_dst" not in name:
                p.copy_(torch.randn(p.shape, generator=g) / p.shape[1] ** 0.5)
            elif p.dim() == 2:                          # grid tables: ~50 cells per box
                p.copy_(0.2 * torch.randn(p.shape, generator=g))
            else:
                p.copy_(torch.randn(p.shape, generator=g))
    net.fit_normalisation(dets.features, links.features)
    return net.eval()


def torch_theta(net: TrackingNet, dets, links):
    with torch.inference_mode():
        return net(TorchDetections.of(dets), TorchLinks.of(links))


def numpy_and_torch_theta(net: TrackingNet, dets, links):
    """(numpy theta, torch theta, the scale of theta) of ``net`` on a window, its total theta_det
    and theta_link checked to agree."""
    expected = torch_theta(net, dets, links)
    got = NumpyTrackingNet(net.config, {k: v.numpy() for k, v in net.state_dict().items()}
                           )(dets, links)
    scale = max(1.0, float(expected.det.abs().max()), float(expected.link.abs().max()))
    assert_close(got.det, expected.det, scale)
    assert_close(got.link, expected.link, scale)
    return got, expected, scale


def assert_close(numpy_value: np.ndarray, torch_value: torch.Tensor, scale: float) -> float:
    diff = float(np.max(np.abs(numpy_value - torch_value.numpy()), initial=0.0))
    assert numpy_value.dtype == np.float32 and numpy_value.shape == tuple(torch_value.shape)
    assert diff <= TOLERANCE * scale, (diff, scale)
    return diff


@pytest.mark.parametrize("case", CASES, ids=case_id)
def test_state_names_and_shapes_are_the_torch_state_dict(case):
    branches, grid_pair = case
    config = NetConfig(branches=branches, hidden=16, grid_hidden=4, grid_pair=grid_pair)
    torch_state = TrackingNet(config).state_dict()
    assert state_shapes(config) == {k: tuple(v.shape) for k, v in torch_state.items()}
    with pytest.raises(ValueError, match="numpy inference computes only"):
        state_shapes(NetConfig(branches=("geometry", "appearance")))


@pytest.mark.parametrize("grid_pair", ["concat", "difference"])
def test_grid_branches_in_the_match_net_only(grid_pair):
    """``det_grids=False``: the detection net has no BEV / frontal-view weights or parts, the
    match net keeps its own; numpy and torch agree on the state and on theta."""
    branches = ("geometry", "bev", "frontal")
    config = NetConfig(branches=branches, hidden=16, grid_hidden=4, grid_pair=grid_pair,
                       det_grids=False)
    shapes = state_shapes(config)
    assert shapes == {k: tuple(v.shape) for k, v in TrackingNet(config).state_dict().items()}
    assert not [k for k in shapes if k.startswith(("detection.bev", "detection.frontal"))]
    assert [k for k in shapes if k.startswith("match.bev")]
    assert set(shapes) < set(state_shapes(replace(config, det_grids=True)))
    graph, dets, links = window(77, True)
    net = random_net(branches, 77, dets, links, grid_pair, det_grids=False)
    got, expected, scale = numpy_and_torch_theta(net, dets, links)
    assert list(got.det_parts) == list(expected.det_parts) == ["geometry", "bias"]
    assert list(got.link_parts) == [*branches, "bias"]
    assert NetConfig.from_dict(config.to_dict()) == config
    old_file = {k: v for k, v in config.to_dict().items() if k != "det_grids"}
    assert NetConfig.from_dict(old_file).det_grids        # files before the setting: True


@pytest.mark.parametrize("ego_motion", [False, True], ids=["no-poses", "ego-motion"])
@pytest.mark.parametrize("case", CASES, ids=case_id)
def test_numpy_forward_equals_the_torch_forward(case, ego_motion):
    branches, grid_pair = case
    seed = 10 + CASES.index(case) + 100 * ego_motion
    graph, dets, links = window(seed, ego_motion)
    net = random_net(branches, seed, dets, links, grid_pair)
    got, expected, scale = numpy_and_torch_theta(net, dets, links)
    assert list(got.det_parts) == list(expected.det_parts)
    assert list(got.link_parts) == list(expected.link_parts) == [*branches, "bias"]
    for name in branches:
        assert_close(got.det_parts[name], expected.det_parts[name], scale)
        assert_close(got.link_parts[name], expected.link_parts[name], scale)
        # Every branch contributes and varies (a dead branch would compare trivially).
        assert float(expected.link_parts[name].std()) > 1e-2
        assert float(expected.det_parts[name].std()) > 1e-2
    assert (got.new, got.end) == (float(expected.new.detach()), float(expected.end.detach()))
    # The cost model chooses numpy by itself, and forced onto torch gives the torch theta.
    model = LearnedCostModel.from_net(net)
    assert model.backend == "numpy"
    on_torch = LearnedCostModel.from_net(net, backend="torch")
    context = CostContext(sensors=SequenceSensors(P2=P2, T_world_from_cam=None))
    a, b = model.costs(graph, context), on_torch.costs(graph, context)
    assert np.max(np.abs(a.theta_link - b.theta_link), initial=0) <= TOLERANCE * scale
    assert set(a.link_parts) == set(b.link_parts)


def test_sparse_sums_match_the_embedding_bag_with_empty_lists():
    from tracker.nets.inputs import Ragged

    rng = np.random.default_rng(0)
    table = rng.normal(size=(50, 3)).astype(np.float32)
    counts = np.array([0, 3, 0, 0, 5, 1, 0])
    ragged = Ragged(rng.integers(0, 50, counts.sum()), np.concatenate([[0], np.cumsum(counts)]))
    bag = torch.nn.EmbeddingBag(50, 3, mode="sum", include_last_offset=True)
    with torch.no_grad():
        bag.weight.copy_(torch.from_numpy(table))
        expected = bag(torch.from_numpy(ragged.values), torch.from_numpy(ragged.offsets))
    got = bag_sum(table, ragged)
    assert np.allclose(got, expected.numpy(), atol=1e-6)
    assert not got[[0, 2, 3, 6]].any() and got[1].any()
    empty = Ragged(np.zeros(0, np.int64), np.zeros(4, np.int64))
    assert bag_sum(table, empty).shape == (3, 3) and not bag_sum(table, empty).any()


class RecordingModel(CostModel):
    """Passes the tracker's calls through and keeps every (graph, context) it was asked for."""

    def __init__(self, inner: CostModel):
        self.inner = inner
        self.calls: list = []

    def costs(self, graph, context):
        self.calls.append((graph, context))
        return self.inner.costs(graph, context)


def test_the_shipped_model_gives_the_torch_theta_and_tracks_on_kitti(kitti_root):
    """Sequence 0003 with the shipped model: every window's theta within float32 rounding of
    the torch forward, and the tracks of the two backends identical."""
    from tracker.sequence import Sequence
    from tracker.tracking import Tracker

    path = default_model_path("Car")
    assert path is not None and path.suffix == ".npz"
    model, config = load_model(path)
    on_torch, _ = load_learned_model(path, backend="torch")
    assert model.backend == "numpy" and on_torch.backend == "torch"
    dets = kitti_root / "detections" / "pointrcnn" / "Car"
    tracks = {}
    for name, m in (("numpy", model), ("torch", on_torch)):
        recording = RecordingModel(m)
        result = Tracker(recording, config, reduced_costs=False, keep_records=False
                         ).track_sequence(Sequence(kitti_root, "0003", dets))
        tracks[name] = result.tracks
    assert len(recording.calls) >= 2 and sum(g.n_link for g, _ in recording.calls) > 1000
    for graph, context in recording.calls:
        a, b = model.costs(graph, context), on_torch.costs(graph, context)
        scale = max(1.0, np.abs(b.theta_link).max(initial=0), np.abs(b.theta_det).max())
        assert np.abs(a.theta_det - b.theta_det).max() <= TOLERANCE * scale
        assert np.abs(a.theta_link - b.theta_link).max(initial=0) <= TOLERANCE * scale
        for part in b.link_parts:
            assert np.abs(a.link_parts[part] - b.link_parts[part]).max(initial=0) \
                <= TOLERANCE * scale
        assert (a.theta_new, a.theta_end) == (b.theta_new, b.theta_end)
    assert len(tracks["numpy"]) > 20
    for field in ("frame", "track_id", "xyz_cam_m", "score"):
        assert np.array_equal(getattr(tracks["numpy"], field), getattr(tracks["torch"], field))


# ----------------------------------------------------------------------------- files
def test_appearance_models_run_on_torch_and_their_theta_is_the_nets():
    boxes = scene(3)
    image = np.random.default_rng(0).integers(0, 255, (375, 1242, 3), dtype=np.uint8)
    sensors = SequenceSensors(P2=P2, image=lambda f: image)
    net = TrackingNet(NetConfig(branches=("geometry", "appearance"), hidden=8, crop_px=32),
                      torch.Generator().manual_seed(3)).eval()
    model = LearnedCostModel.from_net(net)
    assert model.backend == "torch"
    with pytest.raises(ValueError, match="numpy inference computes only"):
        LearnedCostModel.from_net(net, backend="numpy")
    graph = build_graph(boxes, GraphConfig(max_gap=2))
    costs = model.costs(graph, CostContext(sensors=sensors))
    dets = detection_inputs(graph.detections, sensors, 32, False, False)
    expected = torch_theta(net, dets, link_inputs(graph, link_features(graph), None, False))
    assert set(costs.link_parts) == {"geometry", "appearance", "bias"}
    assert np.array_equal(costs.theta_link, expected.link.double().numpy())


def test_npz_files_that_are_not_learned_models_fail_with_their_name(tmp_path):
    net = TrackingNet(NetConfig(branches=("geometry",)), torch.Generator().manual_seed(0))
    state = {k: v.numpy() for k, v in net.state_dict().items()}
    plain = tmp_path / "plain.npz"
    np.savez(plain, **state)                                    # no header
    with pytest.raises(DataError, match="plain.npz: not a learned cost model file .*header"):
        load_model(plain)
    pickled = tmp_path / "pickled.npz"
    np.savez(pickled, __model__=np.array([{"format": FILE_FORMAT}], dtype=object))
    with pytest.raises(DataError, match="pickled.npz: .*unreadable '__model__' header"):
        load_model(pickled)                        # object arrays are never unpickled
    wrong = tmp_path / "wrong.npz"
    np.savez(wrong, __model__=np.array('{"format": "something else"}'))
    with pytest.raises(DataError, match="wrong.npz: not a learned cost model file .*marker"):
        load_model(wrong)
    short = tmp_path / "short.npz"
    write_learned_file(short, net.config, {k: v for k, v in state.items() if k != "match.bias"},
                       None)
    with pytest.raises(DataError, match="short.npz: learned model weights do not fit.*"
                                        "missing \\['match.bias'\\]"):
        load_model(short)
    ints = tmp_path / "ints.npz"
    write_learned_file(ints, net.config, state, None)
    with zipfile.ZipFile(ints, "a") as archive:
        with archive.open("extra.npy", "w") as f:
            np.lib.format.write_array(f, np.arange(3))
    with pytest.raises(DataError, match="ints.npz: array 'extra' has dtype int64"):
        load_model(ints)
    object_weights = tmp_path / "object_weights.npz"
    write_learned_file(object_weights, net.config, state, None)
    with zipfile.ZipFile(object_weights, "a") as archive:
        with archive.open("obj.npy", "w") as f:
            np.lib.format.write_array(f, np.array([object()]), allow_pickle=True)
    with pytest.raises(DataError, match="object_weights.npz: array 'obj' refused by np.load"):
        load_model(object_weights)
    damaged = tmp_path / "damaged.npz"
    damaged.write_bytes(b"PK\x03\x04" + b"\0" * 40)
    with pytest.raises(DataError, match="damaged.npz: not a learned cost model file "
                                        "\\(a damaged zip"):
        load_model(damaged)
    # A file written by the trainer reads back whole.
    good = tmp_path / "good.npz"
    save_learned_model(good, net, None, {"note": "ok"})
    model, tracker = load_model(good)
    assert tracker is None and model.notes == {"note": "ok"}


@pytest.mark.parametrize("branch", ["bev", "frontal"])
def test_a_difference_grid_pair_is_zero_in_the_first_layer_for_the_same_cells(branch):
    """grid_pair="difference": a link between two detections on the same cells gets the
    branch's value at a zero first layer, whatever the position (the concat pairing does not)."""
    graph, dets, links = window(3, False)
    net = random_net((branch,), 3, dets, links, "difference")
    numpy_net = NumpyTrackingNet(net.config, {k: v.numpy() for k, v in net.state_dict().items()})
    cells = getattr(dets, branch)
    src_first, dst_first = numpy_net._pair(branch, cells, cells)
    assert np.abs(src_first + dst_first).max() == 0          # each detection with itself
    assert np.abs(dst_first).max() > 0
    assert f"match.{branch}_dst.weight" not in net.state_dict()


def test_the_mlps_run_on_one_blas_thread_whatever_the_process_allows():
    """The numpy net limits BLAS to one thread around its products (a second OpenBLAS thread
    made them 5-8x slower on a shared 2-core machine), and lifts the limit afterwards."""
    from threadpoolctl import threadpool_info

    def blas_threads() -> int:
        return max(p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas")

    seen = []

    def block(rows: np.ndarray) -> np.ndarray:
        seen.append(blas_threads())
        return rows.sum(axis=1)

    before = blas_threads()
    out = numpy_net._by_row_blocks(block, np.ones((3 * TEST_BLOCK + 1, 4), np.float32))
    assert out.tolist() == [4.0] * (3 * TEST_BLOCK + 1)
    assert seen == [1, 1, 1, 1]
    assert blas_threads() == before
