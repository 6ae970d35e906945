"""Structured hinge loss: its value, when it is zero, and its subgradient y* - y_hat.

The oracle is brute force: every 0/1 assignment of a tiny graph, kept when A y = 0.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from tracker.boxes import BoxesCam
from tracker.features import link_features
from tracker.graph import GraphConfig, build_graph
from tracker.learn.hinge import hamming, structured_hinge, task_weights
from tracker.learn.targets import ground_truth_assignment
from tracker.nets import NetConfig, TorchDetections, TorchLinks, TrackingNet
from tracker.nets.inputs import detection_inputs, link_inputs
from tracker.nets.networks import Theta

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def tiny_graph():
    """Two cars over three frames, the second missing in frame 1 (skip link), plus one false
    detection near the first car in frame 1: 5 detections, a handful of links."""
    xyz = [[0, 1.5, 10], [3, 1.5, 12],            # frame 0: car 0, car 1
           [0.2, 1.5, 10.5], [0.6, 1.5, 10.7],    # frame 1: car 0, a false detection
           [0.4, 1.5, 11], [3.2, 1.5, 12.4]]      # frame 2: car 0, car 1
    n = len(xyz)
    dets = BoxesCam.create(xyz_cam_m=xyz, hwl_m=np.tile([1.5, 1.6, 4.0], (n, 1)),
                           rotation_y_rad=np.zeros(n), frame=[0, 0, 1, 1, 2, 2],
                           cls_name=["Car"] * n, score=[5, 4, 6, 0.5, 5, 4],
                           box2d_px=np.tile([100, 100, 200, 180], (n, 1)))
    graph = build_graph(dets, GraphConfig(max_gap=2, max_speed_mps=4, gate_base_m=0.4))
    gt_id = np.array([0, 1, 0, -1, 0, 1])
    return graph, gt_id


def feasible_assignments(graph) -> np.ndarray:
    """(K, V) every 0/1 y with A y = 0: all detection and link bits, with new / end then fixed
    by flow conservation (kept where they are 0 or 1)."""
    n, m = graph.n_det, graph.n_link
    bits = np.array(list(itertools.product([0, 1], repeat=n + m)), np.int64)
    det, link = bits[:, :n], bits[:, n:]
    incoming = np.zeros((len(bits), n), np.int64)
    outgoing = np.zeros((len(bits), n), np.int64)
    np.add.at(incoming.T, graph.link_dst, link.T)
    np.add.at(outgoing.T, graph.link_src, link.T)
    new, end = det - incoming, det - outgoing
    every = np.concatenate([det, link, new, end], axis=1)
    ok = ((new >= 0) & (new <= 1) & (end >= 0) & (end <= 1)).all(axis=1)
    every = every[ok].astype(np.int8)
    assert np.abs(graph.A @ every.T).max() == 0
    return every


def brute_hinge(theta: np.ndarray, y_hat: np.ndarray, ys: np.ndarray, weight) -> float:
    delta = np.abs(ys - y_hat[None]) @ np.broadcast_to(weight, theta.shape)
    return float((ys @ theta + delta).max() - theta @ y_hat)


def theta_of(vector: np.ndarray, graph, requires_grad: bool = False) -> Theta:
    """A Theta of leaf tensors whose vector() is ``vector`` (new / end entries constant)."""
    n, m = graph.n_det, graph.n_link
    parts = [vector[:n], vector[n:n + m], vector[n + m], vector[2 * n + m]]
    det, link, new, end = (torch.tensor(p, dtype=torch.float64, requires_grad=requires_grad)
                           for p in parts)
    return Theta(det, link, new, end, {}, {})


def random_theta(rng, graph, scale: float = 2.0) -> np.ndarray:
    n, m = graph.n_det, graph.n_link
    return np.concatenate([rng.normal(0, scale, n + m), np.full(n, rng.normal(-1, scale)),
                           np.full(n, rng.normal(-1, scale))])


def test_the_tiny_graph_is_small_enough_to_enumerate():
    graph, gt_id = tiny_graph()
    assert 0 < graph.n_link and graph.n_det + graph.n_link <= 12
    assert (graph.link_gap == 2).any()          # a skip link is part of it


def test_ground_truth_is_feasible_and_follows_the_labels():
    graph, gt_id = tiny_graph()
    y_hat = ground_truth_assignment(graph, gt_id)
    assert np.abs(graph.A @ y_hat).max() == 0
    assert list(y_hat[graph.det_slice]) == [1, 1, 1, 0, 1, 1]
    chosen = {(int(s), int(d)) for s, d, y in zip(graph.link_src, graph.link_dst,
                                                  y_hat[graph.link_slice], strict=True) if y}
    assert chosen == {(0, 2), (2, 4), (1, 5)}   # car 1 bridged by the skip link
    assert (3, 4) in set(zip(graph.link_src.tolist(), graph.link_dst.tolist(), strict=True))
    assert y_hat[graph.new_slice].sum() == 2 and y_hat[graph.end_slice].sum() == 2


@pytest.mark.parametrize("weights", [(1.0, 1.0, 1.0), (2.0, 0.5, 0.25)])
def test_hinge_equals_the_brute_force_maximum(weights):
    graph, gt_id = tiny_graph()
    y_hat = ground_truth_assignment(graph, gt_id)
    ys = feasible_assignments(graph)
    w = task_weights(graph, *weights)
    rng = np.random.default_rng(0)
    for _ in range(25):
        theta = random_theta(rng, graph)
        result = structured_hinge(theta_of(theta, graph), graph, y_hat, "lp", w)
        assert float(result.loss) == pytest.approx(brute_hinge(theta, y_hat, ys, w), abs=1e-6)
        assert result.task_loss == pytest.approx(hamming(result.y_star, y_hat, w))


def test_hinge_is_zero_exactly_when_y_hat_wins_by_its_task_loss_margin():
    graph, gt_id = tiny_graph()
    y_hat = ground_truth_assignment(graph, gt_id)
    ys = feasible_assignments(graph)
    others = ys[np.abs(ys - y_hat).sum(axis=1) > 0]
    rng = np.random.default_rng(1)
    outcomes = set()
    for k in range(200):
        # Move theta towards y_hat by a random amount: some draws meet the margin, some not.
        theta = random_theta(rng, graph, 1.0) + rng.uniform(0, 3) * (2.0 * y_hat - 1.0)
        theta[graph.new_slice] = theta[graph.new_slice][0]
        theta[graph.end_slice] = theta[graph.end_slice][0]
        margin_met = bool((theta @ y_hat - others @ theta
                           - np.abs(others - y_hat).sum(axis=1) >= -1e-9).all())
        loss = float(structured_hinge(theta_of(theta, graph), graph, y_hat, "lp").loss)
        assert loss >= -1e-9
        assert (abs(loss) <= 1e-7) == margin_met, k
        outcomes.add(margin_met)
    assert outcomes == {True, False}


def test_subgradient_is_y_star_minus_y_hat_and_matches_finite_differences():
    graph, gt_id = tiny_graph()
    y_hat = ground_truth_assignment(graph, gt_id)
    ys = feasible_assignments(graph)
    rng = np.random.default_rng(2)
    theta = random_theta(rng, graph)
    t = theta_of(theta, graph, requires_grad=True)
    result = structured_hinge(t, graph, y_hat, "lp")
    result.loss.backward()
    direction = result.y_star.astype(float) - y_hat
    assert np.abs(direction).sum() > 0                 # a theta where y* is not y_hat
    assert np.array_equal(t.det.grad.numpy(), direction[graph.det_slice])
    assert np.array_equal(t.link.grad.numpy(), direction[graph.link_slice])
    assert float(t.new.grad) == direction[graph.new_slice].sum()
    assert float(t.end.grad) == direction[graph.end_slice].sum()
    grad = np.concatenate([direction[:graph.n_det + graph.n_link],
                           np.full(graph.n_det, float(t.new.grad)) / graph.n_det,
                           np.full(graph.n_det, float(t.end.grad)) / graph.n_det])
    # The brute-force hinge is piecewise linear; at a generic theta its slope is y* - y_hat.
    # The new / end entries share one scalar each, so perturb those as a block.
    eps = 1e-5
    n, m = graph.n_det, graph.n_link
    directions = [np.eye(len(theta))[i] for i in range(n + m)]
    directions += [np.r_[np.zeros(n + m), np.ones(n), np.zeros(n)],
                   np.r_[np.zeros(n + m), np.zeros(n), np.ones(n)]]
    for d in directions:
        slope = (brute_hinge(theta + eps * d, y_hat, ys, 1.0)
                 - brute_hinge(theta - eps * d, y_hat, ys, 1.0)) / (2 * eps)
        # grad spreads each scalar's gradient over its n entries, so grad @ block = its grad.
        assert slope == pytest.approx(float(grad @ d), abs=1e-6)


def test_subgradient_flows_through_both_networks_and_the_scalars():
    graph, gt_id = tiny_graph()
    y_hat = ground_truth_assignment(graph, gt_id)
    net = TrackingNet(NetConfig(branches=("geometry", "bev")),
                      torch.Generator().manual_seed(3))
    dets = TorchDetections.of(detection_inputs(graph.detections, None, None))
    links = TorchLinks.of(link_inputs(graph, link_features(graph), None))
    theta = net(dets, links)
    result = structured_hinge(theta, graph, y_hat, "lp")
    params = [p for p in net.parameters() if p.requires_grad]
    by_loss = torch.autograd.grad(result.loss, params, allow_unused=True)
    direction = torch.from_numpy(result.y_star.astype(np.float32) - y_hat.astype(np.float32))
    by_chain = torch.autograd.grad(net(dets, links).vector(), params, grad_outputs=direction,
                                   allow_unused=True)
    names = [name for name, p in net.named_parameters() if p.requires_grad]
    touched = set()
    for name, a, b in zip(names, by_loss, by_chain, strict=True):
        if a is None:
            assert b is None
            continue
        assert torch.allclose(a, b, atol=1e-7), name
        if a.abs().sum() > 0:
            touched.add(name.split(".")[0])
    assert {"detection", "match"} <= touched
    grads = dict(zip(names, by_loss, strict=True))
    assert float(grads["theta_new"]) == float(direction[graph.new_slice].sum())
    assert float(grads["theta_end"]) == float(direction[graph.end_slice].sum())
