"""The detection net's context inputs (tracker.nets.inputs.neighbour_context): each
detection's support in the frames around it, from a hand-built window; a model that reads
them (NetConfig.det_context) runs the same in numpy and torch, learns through the LP's
subgradient, and model files from before read as models without them."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.tracker.test_learn_hinge import tiny_graph
from tests.tracker.test_learn_nets import P2
from tests.tracker.test_learn_numpy import TOLERANCE, assert_close, window
from tracker.boxes import BoxesCam
from tracker.costs import CostContext, SequenceSensors
from tracker.costs.learned import LearnedCostModel
from tracker.errors import ConfigError
from tracker.features import link_features
from tracker.learn.hinge import structured_hinge
from tracker.learn.targets import ground_truth_assignment
from tracker.model_io import default_model_path, load_model
from tracker.nets import NetConfig, NumpyTrackingNet, TorchDetections, TorchLinks, TrackingNet
from tracker.nets.inputs import (
    CONTEXT_MAX_M,
    NET_DET_CONTEXT_NAMES,
    NET_DET_FEATURE_NAMES,
    detection_inputs,
    link_inputs,
    neighbour_context,
)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_each_detection_gets_its_nearest_neighbour_in_the_frames_around_it():
    """A car moving 1 m a frame over frames 0-3, a second detection of it in frame 1 (farther,
    lower score) and an isolated false positive 20 m away in frame 2."""
    xyz = [[0, 1.5, 10], [0, 1.5, 11], [0.5, 1.5, 11.5], [0, 1.5, 12], [20, 1.5, 30],
           [0, 1.5, 13]]
    frame, score = [0, 1, 1, 2, 2, 3], [5.0, 6.0, 1.0, 4.0, 2.0, 7.0]
    boxes = BoxesCam.create(xyz_cam_m=xyz, hwl_m=np.tile([1.5, 1.6, 4.0], (6, 1)),
                            rotation_y_rad=np.zeros(6), frame=frame, score=score)
    c = neighbour_context(boxes)
    names = list(NET_DET_CONTEXT_NAMES)
    assert c.shape == (6, len(names)) and names[:2] == ["neighbour_dist_m2", "neighbour_score_m2"]

    def at(row: int, offset: str) -> tuple[float, float]:
        k = names.index(f"neighbour_dist_{offset}")
        return float(c[row, k]), float(c[row, k + 1])

    assert at(0, "p1") == (pytest.approx(1 / CONTEXT_MAX_M), 1.0)   # det 1, not det 2
    assert at(0, "p2") == (pytest.approx(2 / CONTEXT_MAX_M), -1.0)
    assert at(0, "m1") == (1.0, 0.0)                                  # no frame -1
    assert at(3, "m1") == (pytest.approx(np.hypot(0.5, 0.5) / CONTEXT_MAX_M), -3.0)  # det 2
    assert at(3, "m2") == (pytest.approx(2 / CONTEXT_MAX_M), 1.0)
    assert at(3, "p1") == (pytest.approx(1 / CONTEXT_MAX_M), 3.0)
    assert at(4, "m1") == (1.0, 0.0) and at(4, "p1") == (1.0, 0.0)   # alone: no support
    assert at(2, "p1") == (pytest.approx(np.hypot(0.5, 0.5) / CONTEXT_MAX_M), 3.0)


def test_the_detection_features_end_with_the_context_columns():
    graph, _ = tiny_graph()
    features = detection_inputs(graph.detections, None, None).features
    assert features.shape[1] == len(NET_DET_FEATURE_NAMES) + len(NET_DET_CONTEXT_NAMES)
    assert np.array_equal(features[:, len(NET_DET_FEATURE_NAMES):],
                          neighbour_context(graph.detections).astype(np.float32))


def test_a_model_with_context_runs_the_same_in_numpy_and_torch():
    graph, dets, links = window(7, False)
    config = NetConfig(branches=("geometry",), hidden=16, det_context=True)
    net = TrackingNet(config, torch.Generator().manual_seed(7))
    with torch.no_grad():
        for p in net.parameters():
            if p.dim() == 2:
                p.copy_(torch.randn(p.shape) / p.shape[1] ** 0.5)
    net.fit_normalisation(dets.features, links.features)
    net.eval()
    assert net.detection.geometry.hidden.weight.shape[1] == config.n_det_features
    with torch.inference_mode():
        expected = net(TorchDetections.of(dets), TorchLinks.of(links))
    got = NumpyTrackingNet(config, {k: v.numpy() for k, v in net.state_dict().items()}
                           )(dets, links)
    scale = max(1.0, float(expected.det.abs().max()))
    assert_close(got.det, expected.det, scale)
    # The cost model computes the context columns for such a model (and only for it).
    costs = LearnedCostModel.from_net(net).costs(graph, CostContext(
        sensors=SequenceSensors(P2=P2)))
    assert np.max(np.abs(costs.theta_det - got.det)) <= TOLERANCE * scale
    # The context columns count: zeroing them changes theta_det.
    blank = type(dets)(dets.features.copy(), dets.bev, dets.frontal, dets.crops)
    blank.features[:, len(NET_DET_FEATURE_NAMES):] = 0
    assert np.abs(NumpyTrackingNet(config, {k: v.numpy() for k, v in net.state_dict().items()}
                                   )(blank, links).det - got.det).max() > 10 * TOLERANCE


def test_the_context_weights_learn_through_the_lps_subgradient():
    graph, gt_id = tiny_graph()
    y_hat = ground_truth_assignment(graph, gt_id)
    net = TrackingNet(NetConfig(branches=("geometry",), det_context=True),
                      torch.Generator().manual_seed(3))
    dets = TorchDetections.of(detection_inputs(graph.detections, None, None))
    links = TorchLinks.of(link_inputs(graph, link_features(graph), None))
    theta = net(dets, links)
    result = structured_hinge(theta, graph, y_hat, "lp")
    assert float(result.loss.detach()) > 0
    weight = net.detection.geometry.hidden.weight
    by_loss, = torch.autograd.grad(result.loss, [weight])
    direction = torch.from_numpy(result.y_star.astype(np.float32) - y_hat.astype(np.float32))
    by_chain, = torch.autograd.grad(net(dets, links).vector(), [weight],
                                    grad_outputs=direction)
    assert torch.allclose(by_loss, by_chain, atol=1e-7)
    assert by_loss[:, len(NET_DET_FEATURE_NAMES):].abs().sum() > 0   # the context columns


def test_models_from_before_read_without_context_and_bad_values_are_refused():
    model, _ = load_model(default_model_path("Car"))
    assert model.config.det_context is False
    assert NetConfig.from_dict({"branches": ["geometry"]}).det_context is False
    with pytest.raises(ConfigError, match="det_context"):
        NetConfig(det_context="yes")
