"""Cost interface, link features, the spatial model and its fitting helpers."""

from __future__ import annotations

import json
from dataclasses import fields, replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.synthetic import scene
from tracker.association import match_to_ground_truth
from tracker.boxes import MAX_ABS_SCORE, MAX_ABS_XZ_M, MAX_SIZE_M, BoxesCam
from tracker.costs import CostContext, Costs, SpatialCostModel
from tracker.features import (
    DET_FEATURE_NAMES,
    LINK_FEATURE_NAMES,
    detection_features,
    link_features,
    with_exact_iou,
    yaw_difference,
)
from tracker.graph import GraphConfig, build_graph
from tracker.learn.spatial_fit import fit_logistic
from tracker.model_io import default_model_path, load_model
from tracker.solve import solve


def cars(frames, xs, zs, score=5.0, yaw=0.0, lengths=4.0) -> BoxesCam:
    n = len(frames)
    xyz = np.column_stack([np.asarray(xs, float), np.full(n, 1.6), np.asarray(zs, float)])
    hwl = np.column_stack([np.full(n, 1.5), np.full(n, 1.6), np.broadcast_to(lengths, n)])
    box2d = np.column_stack([100 + 10 * np.arange(n), np.full(n, 100.0),
                             180 + 10 * np.arange(n), np.full(n, 160.0)])
    return BoxesCam.create(xyz_cam_m=xyz, hwl_m=hwl, rotation_y_rad=np.broadcast_to(yaw, n),
                           frame=frames, cls_name=["Car"] * n, box2d_px=box2d,
                           score=np.broadcast_to(score, n))


def test_costs_vector_follows_the_variable_layout():
    c = Costs(np.array([1.0, 2.0]), np.array([7.0]), theta_new=-3.0, theta_end=-4.0)
    assert c.vector().tolist() == [1.0, 2.0, 7.0, -3.0, -3.0, -4.0, -4.0]


def test_constant_velocity_prediction_removes_the_motion():
    dets = cars([0, 1, 2], [0.0, 1.0, 2.0], [20.0, 20.0, 20.0])      # 1 m / frame along x
    graph = build_graph(dets, GraphConfig(max_gap=2))
    still = link_features(graph)
    np.testing.assert_allclose(still.residual_m, still.distance_m)
    assert not still.has_prediction.any()
    moving = link_features(graph, np.tile([1.0, 0.0, 0.0], (3, 1)))
    np.testing.assert_allclose(moving.residual_m, 0.0, atol=1e-12)
    np.testing.assert_allclose(moving.iou_bev, 1.0)
    assert moving.has_prediction.all()
    np.testing.assert_allclose(moving.distance_m, graph.link_gap * 1.0)
    assert moving.matrix().shape == (graph.n_link, len(LINK_FEATURE_NAMES))


def test_unknown_velocity_at_one_end_uses_the_other():
    graph = build_graph(cars([0, 1], [0.0, 2.0], [20.0, 20.0]))
    velocity = np.array([[np.nan] * 3, [2.0, 0.0, 0.0]])
    assert link_features(graph, velocity).residual_m[0] == pytest.approx(0.0)


def test_yaw_difference_ignores_front_back_flips():
    np.testing.assert_allclose(yaw_difference([0.0, 0.0, 0.1], [np.pi, np.pi / 2, -0.1]),
                               [0.0, np.pi / 2, 0.2], atol=1e-12)


def test_spatial_model_prefers_confident_detections_and_close_links():
    model = SpatialCostModel()
    dets = cars([0, 0, 1], [0.0, 3.0, 0.2], [20.0, 20.0, 20.0], score=[6.0, -1.0, 6.0])
    graph = build_graph(dets)
    costs = model.costs(graph, CostContext())
    assert costs.theta_det[0] > costs.theta_det[1]
    near = np.flatnonzero(graph.link_src == 0)[0]
    far = np.flatnonzero(graph.link_src == 1)[0]
    assert costs.theta_link[near] > costs.theta_link[far]
    assert costs.theta_new == costs.theta_end == -model.new_end_cost


def test_gap_penalty_is_charged_per_skipped_frame():
    graph = build_graph(cars([0, 1, 2, 3], [0.0] * 4, [20.0] * 4), GraphConfig(max_gap=3))
    zero = SpatialCostModel(link_weights=(0.0,) * len(LINK_FEATURE_NAMES), link_bias=0.0,
                            link_scale=1.0, link_offset=0.5, gap_penalty=2.0)
    theta = zero.costs(graph).theta_link
    np.testing.assert_allclose(theta, 0.5 - 2.0 * (graph.link_gap - 1))


def test_model_json_round_trip_and_validation(tmp_path):
    model = replace(SpatialCostModel(), det_offset=0.3, gap_penalty=0.7)
    assert SpatialCostModel.from_dict(json.loads(json.dumps(model.to_dict()))) == model
    with pytest.raises(ValueError, match="link_weights"):
        SpatialCostModel(link_weights=(1.0, 2.0))
    with pytest.raises(ValueError, match="finite"):
        SpatialCostModel(det_offset=float("nan"))
    bad = model.to_dict()
    bad["det_feature_names"] = ["score"]
    with pytest.raises(ValueError, match="det_feature_names"):
        SpatialCostModel.from_dict(bad)


def test_detection_features_shape_and_image_side_flag():
    dets = cars([0, 0], [0.0, 1.0], [10.0, 30.0])
    dets = dets.replace(box2d_px=np.array([[0.0, 100, 50, 150], [300, 100, 400, 180]]))
    psi = detection_features(dets)
    assert psi.shape == (2, len(DET_FEATURE_NAMES))
    assert psi[:, DET_FEATURE_NAMES.index("at_image_side")].tolist() == [1.0, 0.0]
    np.testing.assert_allclose(psi[:, DET_FEATURE_NAMES.index("log_height_px")],
                               np.log([50.0, 80.0]))


def test_fit_logistic_recovers_known_weights():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(20000, 2))
    p = 1 / (1 + np.exp(-(X @ [2.0, -1.0] + 0.5)))
    y = (rng.random(20000) < p).astype(float)
    w, b = fit_logistic(X, y, l2=0.0)
    np.testing.assert_allclose(w, [2.0, -1.0], atol=0.1)
    assert b == pytest.approx(0.5, abs=0.1)


def test_ground_truth_matching_is_one_to_one_by_2d_iou():
    gt = cars([0, 0, 1], [0.0, 5.0, 0.0], [20.0, 20.0, 20.0])
    gt = gt.replace(track_id=np.array([7, 8, 7]),
                    cls=np.array(["Car", "Van", "Car"], dtype="<U16"),
                    box2d_px=np.array([[0.0, 0, 100, 100], [200, 0, 300, 100], [0, 0, 100, 100]]))
    dets = cars([0, 0, 0, 1], [0.0] * 4, [20.0] * 4)
    dets = dets.replace(box2d_px=np.array([[2.0, 0, 100, 100], [0, 0, 98, 100],
                                           [205, 0, 300, 100], [500, 0, 600, 100]]))
    gt_id, neutral = match_to_ground_truth(dets, gt)
    assert sorted(gt_id[:2].tolist()) == [-1, 7]            # two candidates, one label
    assert gt_id[2] == 8 and neutral.tolist() == [False, False, True, False]
    assert gt_id[3] == -1                                     # no overlap in frame 1


def test_exact_iou_on_the_bound_features_equals_the_features_to_the_last_bit():
    rng = np.random.default_rng(0)
    frames = np.repeat(np.arange(6), 5)
    dets = cars(frames, rng.uniform(-4, 4, 30), rng.uniform(15, 25, 30),
                yaw=rng.uniform(-0.3, 0.3, 30))
    graph = build_graph(dets, GraphConfig(max_gap=3))
    velocity = np.where(rng.random((30, 1)) < 0.7, rng.normal(0, 0.5, (30, 3)), np.nan)
    for v in (None, velocity):
        keep = rng.random(graph.n_link) < 0.6
        bounds = link_features(graph, v, iou_upper_bound=True).with_links(keep)
        reduced = graph.with_links(keep)
        exact = with_exact_iou(bounds, reduced, v)
        expected = link_features(reduced, v)
        assert (expected.iou_bev > 0).any()
        for f in fields(expected):
            np.testing.assert_array_equal(getattr(exact, f.name), getattr(expected, f.name))


# -------------------------------------------------- bounded costs: one outlier moves nothing else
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
