"""Detection graph: gating, skip links, ego-motion, the layout of y and the flow matrix A."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from tracker.boxes import BoxesCam
from tracker.graph import GraphConfig, build_graph, constraint_matrix, tracks_from_solution


def boxes(frames, xs, zs=None, cls="Car") -> BoxesCam:
    n = len(frames)
    zs = np.full(n, 20.0) if zs is None else np.asarray(zs, float)
    xyz = np.column_stack([np.asarray(xs, float), np.full(n, 1.5), zs])
    return BoxesCam.create(xyz_cam_m=xyz, hwl_m=np.tile([1.5, 1.6, 4.0], (n, 1)),
                           rotation_y_rad=np.zeros(n), frame=frames, cls_name=[cls] * n,
                           score=np.ones(n))


def pairs(graph) -> set[tuple[int, int]]:
    return set(zip(graph.link_src.tolist(), graph.link_dst.tolist(), strict=True))


def test_gating_keeps_near_pairs_of_consecutive_frames_only():
    # Frame 0: x = 0 and x = 30; frame 1: x = 1 (near the first); frame 2: x = 1.5.
    g = build_graph(boxes([0, 0, 1, 2], [0.0, 30.0, 1.0, 1.5]), GraphConfig(max_gap=1))
    assert pairs(g) == {(0, 2), (2, 3)}
    assert (g.link_gap == 1).all()


def test_skip_links_join_frames_up_to_max_gap():
    g = build_graph(boxes([0, 1, 2, 3], [0.0, 0.5, 1.0, 1.5]), GraphConfig(max_gap=2))
    assert pairs(g) == {(0, 1), (1, 2), (2, 3), (0, 2), (1, 3)}
    gap = dict(zip(zip(g.link_src.tolist(), g.link_dst.tolist(), strict=True),
                   g.link_gap.tolist(), strict=True))
    assert gap[(0, 2)] == 2 and gap[(0, 1)] == 1


def test_gate_radius_grows_with_gap():
    config = GraphConfig(max_gap=2, max_speed_mps=10.0, gate_base_m=0.5)  # 1.5 m, then 2.5 m
    g = build_graph(boxes([0, 1, 2], [0.0, 2.0, 2.0]), config)
    assert pairs(g) == {(1, 2), (0, 2)}


def test_classes_must_agree():
    dets = BoxesCam.concatenate([boxes([0], [0.0], cls="Car"), boxes([1], [0.1], cls="Cyclist")])
    assert build_graph(dets, GraphConfig()).n_link == 0
    assert build_graph(dets, GraphConfig(match_class=False)).n_link == 1


def test_detections_are_frame_sorted_and_links_index_them():
    g = build_graph(boxes([2, 0, 1], [1.0, 0.0, 0.5]))
    assert g.detections.frame.tolist() == [0, 1, 2]
    assert pairs(g) == {(0, 1), (1, 2)}


def test_ego_motion_compensation_links_a_static_object_seen_from_a_moving_car():
    # The camera drives 3 m forward (+z) per frame; a parked car at world z = 30 appears 3 m
    # nearer each frame. Without poses the 3 m jump exceeds a 2 m gate; with poses it is 0.
    n = 4
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 2, 3] = 3.0 * np.arange(n)
    dets = boxes(np.arange(n), np.zeros(n), 30.0 - 3.0 * np.arange(n))
    config = GraphConfig(max_speed_mps=5.0, gate_base_m=1.5)
    assert build_graph(dets, config).n_link == 0
    g = build_graph(dets, config, T_world_from_cam=poses)
    assert pairs(g) == {(0, 1), (1, 2), (2, 3)}
    np.testing.assert_allclose(g.boxes_ref.xyz_cam_m[:, 2], 30.0)
    np.testing.assert_allclose(g.detections.xyz_cam_m[:, 2], dets.xyz_cam_m[:, 2])


def test_constraint_matrix_is_a_sparse_network_matrix():
    g = build_graph(boxes([0, 0, 1, 1, 2], [0.0, 3.0, 0.5, 3.2, 0.8]))
    n, n_link = g.n_det, g.n_link
    assert sp.issparse(g.A) and g.A.format == "csr"
    assert g.A.shape == (2 * n, 3 * n + n_link) == (g.n_constraints, g.n_variables)
    # Negating the "out" rows leaves at most one +1 and one -1 per column: totally unimodular.
    signed = g.A.toarray()
    signed[n:] *= -1
    assert ((signed == 1).sum(axis=0) <= 1).all() and ((signed == -1).sum(axis=0) <= 1).all()
    # Slices tile the variable vector in the documented order.
    assert (g.det_slice.stop, g.link_slice.stop, g.new_slice.stop, g.end_slice.stop) == \
        (n, n + n_link, 2 * n + n_link, 3 * n + n_link)


def test_a_track_satisfies_the_constraints_and_a_broken_one_does_not():
    g = build_graph(boxes([0, 1, 2], [0.0, 0.5, 1.0]))
    y = np.zeros(g.n_variables)
    y[g.det_slice] = 1
    y[g.link_slice] = 1
    y[g.new_slice.start + 0] = 1
    y[g.end_slice.start + 2] = 1
    assert np.abs(g.A @ y).max() == 0
    y[g.end_slice.start + 2] = 0
    assert np.abs(g.A @ y).max() == 1


def test_tracks_from_solution_labels_chains_in_first_frame_order():
    g = build_graph(boxes([0, 0, 1, 1, 2], [0.0, 5.0, 0.2, 5.2, 0.4]))
    y = np.zeros(g.n_variables, np.int8)
    chosen = {(0, 2), (2, 4), (1, 3)}
    for l, pair in enumerate(zip(g.link_src.tolist(), g.link_dst.tolist(), strict=True)):
        y[g.link_slice.start + l] = pair in chosen
    y[g.det_slice] = 1
    assert tracks_from_solution(g, y).tolist() == [0, 1, 0, 1, 0]
    y[g.det_slice.start + 1] = 0      # unselect detection 1 (and its link)
    keep = [p != (1, 3) for p in zip(g.link_src.tolist(), g.link_dst.tolist(), strict=True)]
    y[g.link_slice] *= np.array(keep, np.int8)
    assert tracks_from_solution(g, y).tolist() == [0, -1, 0, 1, 0]


def test_empty_window_gives_an_empty_graph():
    g = build_graph(BoxesCam.empty(), GraphConfig(max_gap=3))
    assert g.n_det == g.n_link == 0 and g.A.shape == (0, 0)
    assert tracks_from_solution(g, np.zeros(0)).shape == (0,)
    assert constraint_matrix(0, np.zeros(0, int), np.zeros(0, int)).shape == (0, 0)


def test_velocity_gate_keeps_links_that_follow_the_prediction():
    # Two cars 4 m apart in x, both moving +1 m / frame in x. Without velocities the 4 m
    # cross links are inside the wide gate; with velocities only the two true chains remain,
    # plus links of detections that have no estimate.
    frames = [0, 0, 1, 1, 2]
    xs = [0.0, 4.0, 1.0, 5.0, 2.0]
    config = GraphConfig(max_gap=2, gate_base_m=0.5, max_residual_mpf=0.5)
    wide = build_graph(boxes(frames, xs), config)
    assert (1, 2) in pairs(wide) and (2, 3 + 1) in pairs(wide)
    velocity = np.tile([1.0, 0.0, 0.0], (5, 1))
    gated = build_graph(boxes(frames, xs), config, velocity_mpf=velocity)
    assert pairs(gated) == {(0, 2), (2, 4), (0, 4), (1, 3)}
    velocity[4] = np.nan                       # a detection without an estimate: still gated
    assert pairs(build_graph(boxes(frames, xs), config, velocity_mpf=velocity)) == \
        pairs(gated)                           # by the other end's estimate
    assert gated.A.shape == (10, 15 + gated.n_link)
