"""The networks: sparse grid layers equal dense FC layers, batches equal single windows, the
branches follow the inputs, the paper's initialisation, model files."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tracker.boxes import BoxesCam
from tracker.costs import CostContext, SequenceSensors
from tracker.costs.learned import LearnedCostModel, load_learned_model, save_learned_model
from tracker.errors import DataError
from tracker.features import FRONTAL_WH, bev_occupancy, frontal_view, link_features
from tracker.graph import GraphConfig, build_graph
from tracker.model_io import load_model
from tracker.nets import (
    DetectionInputs,
    LinkInputs,
    NetConfig,
    TorchDetections,
    TorchLinks,
    TrackingNet,
    detection_inputs,
    footprint_cells,
    frontal_cells,
    link_inputs,
)
from tracker.nets.init import truncated_normal_

P2 = np.array([[721.5, 0, 609.6, 44.9], [0, 721.5, 172.9, 0.2], [0, 0, 1, 0.003]])


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def scene(seed: int, n_frames: int = 4, per_frame: int = 3) -> BoxesCam:
    """Cars ahead of the camera drifting slowly, with image boxes from the projection."""
    from tracker.geometry import project_boxes_to_image

    rng = np.random.default_rng(seed)
    base = np.column_stack([rng.uniform(-8, 8, per_frame), np.full(per_frame, 1.6),
                            rng.uniform(8, 40, per_frame)])
    xyz = np.concatenate([base + [0.3 * t, 0, 0.5 * t] for t in range(n_frames)])
    n = len(xyz)
    boxes = BoxesCam.create(xyz_cam_m=xyz, hwl_m=np.tile([1.5, 1.7, 4.2], (n, 1)),
                            rotation_y_rad=rng.uniform(-np.pi, np.pi, n),
                            frame=np.repeat(np.arange(n_frames), per_frame), cls_name="Car",
                            score=rng.normal(3, 3, n))
    box2d, _ = project_boxes_to_image(boxes, P2)
    return boxes.replace(box2d_px=np.nan_to_num(box2d))


def window_inputs(boxes: BoxesCam, sensors=None, crop_px=None):
    graph = build_graph(boxes, GraphConfig(max_gap=2))
    return graph, detection_inputs(graph.detections, sensors, crop_px), \
        link_inputs(graph, link_features(graph), None)


def test_footprint_cells_are_the_cells_of_the_occupancy_grid():
    boxes = scene(0, n_frames=6, per_frame=5)
    cells = footprint_cells(boxes)
    dense = bev_occupancy(boxes).reshape(len(boxes), -1)
    for i in range(len(boxes)):
        listed = cells.values[cells.offsets[i]:cells.offsets[i + 1]]
        assert len(listed) > 0 and set(listed.tolist()) == set(np.flatnonzero(dense[i]).tolist())
    front = frontal_cells(boxes, P2)
    grids = frontal_view(boxes, P2).reshape(len(boxes), -1)
    for i in range(len(boxes)):
        assert set(front.values[front.offsets[i]:front.offsets[i + 1]].tolist()) == \
            set(np.flatnonzero(grids[i]).tolist())
    assert FRONTAL_WH[0] * FRONTAL_WH[1] == grids.shape[1]


def test_sparse_first_layer_equals_a_dense_fully_connected_layer_on_the_grid():
    boxes = scene(1)
    net = TrackingNet(NetConfig(branches=("bev",)), torch.Generator().manual_seed(0))
    table = net.detection.bev_table
    inputs = TorchDetections.of(detection_inputs(boxes, None, None))
    sparse = table(inputs.bev.values, inputs.bev.offsets)
    grids = torch.from_numpy(bev_occupancy(boxes).reshape(len(boxes), -1).astype(np.float32))
    dense = grids @ table.weight               # W g: the FC layer on the one-hot grid
    assert torch.allclose(sparse, dense, atol=1e-7)


def test_a_batch_of_windows_gives_each_window_its_own_theta():
    net = TrackingNet(NetConfig(branches=("geometry", "bev", "frontal")),
                      torch.Generator().manual_seed(1))
    sensors = SequenceSensors(P2=P2)
    parts = [window_inputs(scene(s), sensors) for s in (2, 3)]
    singles = [net(TorchDetections.of(d), TorchLinks.of(link)) for _, d, link in parts]
    dets = DetectionInputs.concatenate([d for _, d, _ in parts])
    links = LinkInputs.concatenate([link for _, _, link in parts],
                                   [g.n_det for g, _, _ in parts])
    batched = net(TorchDetections.of(dets), TorchLinks.of(links))
    n0, l0 = parts[0][0].n_det, parts[0][0].n_link
    assert torch.allclose(batched.det[:n0], singles[0].det, atol=1e-6)
    assert torch.allclose(batched.det[n0:], singles[1].det, atol=1e-6)
    assert torch.allclose(batched.link[:l0], singles[0].link, atol=1e-6)
    assert torch.allclose(batched.link[l0:], singles[1].link, atol=1e-6)
    assert l0 > 0 and len(batched.link) == l0 + parts[1][0].n_link


def test_branches_follow_the_inputs_present():
    net = TrackingNet(NetConfig(), torch.Generator().manual_seed(2))
    boxes = scene(4)
    image = np.random.default_rng(0).integers(0, 255, (375, 1242, 3), dtype=np.uint8)
    detections_only = window_inputs(boxes)                  # no calibration, no images
    with_images = window_inputs(boxes, SequenceSensors(P2=P2, image=lambda f: image), 64)
    for (_, d, link), expected in ((detections_only, {"geometry", "bev", "bias"}),
                                   (with_images, {"geometry", "bev", "frontal", "appearance",
                                                  "bias"})):
        theta = net(TorchDetections.of(d), TorchLinks.of(link))
        assert set(theta.det_parts) == expected and set(theta.link_parts) == expected
        # The parts add up to theta exactly (the replay shows them as contributions).
        assert torch.allclose(sum(theta.link_parts.values()), theta.link, atol=1e-6)
        assert torch.allclose(sum(theta.det_parts.values()), theta.det, atol=1e-6)
    assert with_images[1].crops.shape == (len(boxes), 3, 64, 64)
    assert detections_only[1].crops is None and detections_only[1].frontal is None


def test_fully_connected_weights_start_as_the_papers_truncated_normal():
    net = TrackingNet(NetConfig(branches=("geometry", "bev")), torch.Generator().manual_seed(5))
    weights = torch.cat([m.weight.detach().flatten() for m in net.modules()
                         if isinstance(m, (torch.nn.Linear, torch.nn.EmbeddingBag))])
    # A normal truncated at 2 std keeps 88 % of its std.
    assert float(weights.abs().max()) <= 2e-3
    assert float(weights.std()) == pytest.approx(8.8e-4, rel=0.05)
    again = TrackingNet(NetConfig(branches=("geometry", "bev")), torch.Generator().manual_seed(5))
    assert all(torch.equal(a, b) for a, b in zip(net.state_dict().values(),
                                                  again.state_dict().values(), strict=True))
    # Redrawing, not clipping: nothing piles up at the bounds.
    big = truncated_normal_(torch.empty(200_000), 1.0, torch.Generator().manual_seed(0))
    # (clipping would put the 4.6 % beyond 2 std at the bound; redrawing leaves ~0.1 % there)
    assert float(big.abs().max()) <= 2.0 and float((big.abs() > 1.99).float().mean()) < 0.005


def test_model_file_round_trip_and_costs(tmp_path):
    net = TrackingNet(NetConfig(branches=("geometry", "bev", "frontal")),
                      torch.Generator().manual_seed(6))
    with torch.no_grad():
        net.theta_new.fill_(-1.5)
    path = tmp_path / "model.npz"
    save_learned_model(path, net, {"cls": "Car"}, {"trained_on": ["0000"]})
    model, tracker = load_model(path)
    assert isinstance(model, LearnedCostModel) and tracker is not None and tracker.cls == "Car"
    assert model.notes["trained_on"] == ["0000"] and model.backend == "numpy"
    graph = build_graph(scene(7), GraphConfig(max_gap=2))
    context = CostContext(sensors=SequenceSensors(P2=P2))
    costs = model.costs(graph, context)
    # The file holds the net's weights exactly: the same backend gives the same theta.
    again = LearnedCostModel.from_net(net).costs(graph, context)
    assert np.array_equal(costs.theta_link, again.theta_link)
    assert np.array_equal(costs.theta_det, again.theta_det)
    assert costs.theta_new == pytest.approx(-1.5)
    assert set(costs.link_parts) == {"geometry", "bev", "frontal", "bias"}


def test_files_that_are_not_learned_models_fail_with_their_name(tmp_path):
    stranger = tmp_path / "stranger.pt"
    torch.save({"weights": torch.zeros(3)}, stranger)
    with pytest.raises(DataError, match="stranger.pt: not a model file: a torch / pickle"):
        load_learned_model(stranger)
    pickled = tmp_path / "pickled.pt"
    torch.save({"format": "mot-workbench/learned-cost-model", "obj": object()}, pickled)
    with pytest.raises(DataError, match="pickled.pt: not a model file: a torch / pickle"):
        load_model(pickled)                     # pickles are never loaded
    text = tmp_path / "notes.pt"
    text.write_bytes(b"\x89PNG not a model")
    with pytest.raises(DataError, match="notes.pt: not a model file"):
        load_model(text)
    with pytest.raises(DataError, match="missing.pt: model file not found"):
        load_model(tmp_path / "missing.pt")


def test_vgg16_layout_has_torchvision_names_and_loads_a_local_state_dict(tmp_path):
    from tracker.nets.vgg import SMALL_LAYOUT, VGG16_LAYOUT, VggTrunk, load_torchvision_features

    vgg16 = VggTrunk(VGG16_LAYOUT)
    convs = [k for k in vgg16.state_dict() if k.startswith("features.") and k.endswith(".weight")]
    # torchvision's vgg16().features: the 13 convolutions sit at these indices.
    assert [int(k.split(".")[1]) for k in convs] == [0, 2, 5, 7, 10, 12, 14, 17, 19, 21, 24,
                                                     26, 28]
    assert vgg16.state_dict()["features.28.weight"].shape == (512, 512, 3, 3)
    # A torchvision-format file (features.* plus classifier.*) loads into the trunk.
    source = VggTrunk(SMALL_LAYOUT)
    state = {f"features.{k}": v for k, v in source.features.state_dict().items()}
    state["classifier.0.weight"] = torch.zeros(2, 2)
    path = tmp_path / "vgg_small.pth"
    torch.save(state, path)
    target = VggTrunk(SMALL_LAYOUT)
    load_torchvision_features(target, path)
    assert all(torch.equal(a, b) for a, b in zip(source.features.state_dict().values(),
                                                  target.features.state_dict().values(),
                                                  strict=True))
    with pytest.raises(DataError, match="vgg_small.pth: VGG weights do not fit the layout"):
        load_torchvision_features(vgg16, path)


def test_windows_without_links_batch_with_ego_compensated_ones():
    poses = np.tile(np.eye(4), (4, 1, 1))
    poses[:, 0, 3] = np.arange(4) * 0.5                    # the camera moves along x
    boxes = scene(8)
    graph = build_graph(boxes, GraphConfig(max_gap=2), poses)
    links = link_inputs(graph, link_features(graph), poses)
    lone = build_graph(scene(9, n_frames=1, per_frame=2), GraphConfig(max_gap=2), poses)
    empty = link_inputs(lone, link_features(lone), poses)
    assert len(empty) == 0 and links.bev_src is not None
    batch = LinkInputs.concatenate([empty, links], [lone.n_det, graph.n_det])
    assert len(batch) == len(links) and batch.bev_src is not None
    assert np.array_equal(batch.src, links.src + lone.n_det)
