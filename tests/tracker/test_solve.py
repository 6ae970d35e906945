"""Exact inference: LP == min-cost flow == the integer optimum, duals, loss-augmented inference."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import Bounds, LinearConstraint, milp

from tests.synthetic import scene
from tracker.boxes import BoxesCam
from tracker.costs import Costs, SpatialCostModel
from tracker.graph import GraphConfig, build_graph
from tracker.solve import THETA_LIMIT, Solution, solve, solve_loss_augmented


def random_graph(seed: int, n_frames: int, per_frame: int, max_gap: int):
    """Detections scattered in a 6 m square (dense enough for many candidate links)."""
    rng = np.random.default_rng(seed)
    counts = rng.integers(0, per_frame + 1, n_frames)
    frames = np.repeat(np.arange(n_frames), counts)
    n = len(frames)
    xyz = np.column_stack([rng.uniform(0, 6, n), np.full(n, 1.5), rng.uniform(10, 16, n)])
    dets = BoxesCam.create(xyz_cam_m=xyz, hwl_m=np.tile([1.5, 1.6, 4.0], (n, 1)),
                           rotation_y_rad=np.zeros(n), frame=frames, cls_name=["Car"] * n,
                           score=rng.normal(size=n))
    graph = build_graph(dets, GraphConfig(max_gap=max_gap, max_speed_mps=30, gate_base_m=1.0))
    costs = Costs(theta_det=rng.normal(0.5, 1.5, n), theta_link=rng.normal(0.0, 1.0, graph.n_link),
                  theta_new=float(rng.uniform(-2, 0)), theta_end=float(rng.uniform(-2, 0)))
    return graph, costs


def integer_optimum(graph, theta: np.ndarray) -> tuple[float, np.ndarray]:
    """Oracle: scipy's MILP (HiGHS branch and bound) with every variable binary."""
    if graph.n_variables == 0:
        return 0.0, np.zeros(0)
    res = milp(-theta, constraints=LinearConstraint(graph.A, 0, 0),
               integrality=np.ones(graph.n_variables), bounds=Bounds(0, 1))
    assert res.success
    return -res.fun, np.rint(res.x)


def check_solution(graph, theta: np.ndarray, sol: Solution) -> None:
    assert sol.y.dtype == np.int8 and set(np.unique(sol.y)) <= {0, 1}
    assert np.abs(graph.A @ sol.y).max(initial=0) == 0
    assert sol.objective == pytest.approx(float(theta @ sol.y), abs=1e-9)
    assert sol.n_variables == graph.n_variables and sol.n_constraints == graph.n_constraints
    # Reduced costs certify optimality: >= 0 for variables at 1, <= 0 for variables at 0.
    rc = sol.reduced_cost
    assert rc.shape == (graph.n_variables,)
    assert (rc[sol.y == 1] >= -1e-6).all() and (rc[sol.y == 0] <= 1e-6).all()


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_frames=st.integers(1, 6),
       per_frame=st.integers(1, 4), max_gap=st.integers(1, 3))
def test_lp_and_mcf_find_the_integer_optimum(seed, n_frames, per_frame, max_gap):
    graph, costs = random_graph(seed, n_frames, per_frame, max_gap)
    theta = costs.vector()
    best, _ = integer_optimum(graph, theta)
    lp, mcf = solve(graph, costs, "lp"), solve(graph, costs, "mcf")
    for sol in (lp, mcf):
        check_solution(graph, theta, sol)
        assert sol.objective == pytest.approx(best, abs=1e-4)
    # Continuous random costs: the optimum is unique (ties have probability 0).
    np.testing.assert_array_equal(lp.y, mcf.y)
    # Strong duality: with w = max(0, theta - A^T u) the dual of the box-constrained LP has
    # objective sum(w) = sum(max(reduced cost, 0)), equal to the primal optimum only for optimal
    # duals (weak duality makes it larger for any other u).
    for sol in (lp, mcf):
        assert np.maximum(sol.reduced_cost, 0.0).sum() == pytest.approx(best, abs=1e-3)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), solver=st.sampled_from(["lp", "mcf"]))
def test_loss_augmented_inference_matches_the_hamming_oracle(seed, solver):
    graph, costs = random_graph(seed, 4, 3, 2)
    theta = costs.vector()
    y_star = solve(graph, costs, solver).y.astype(float)
    sol = solve_loss_augmented(graph, costs, y_star, solver)
    hamming = float(np.abs(sol.y - y_star).sum())
    # The objective is theta . y + Hamming(y, y_hat), and it is the oracle's optimum of that.
    assert sol.objective == pytest.approx(float(theta @ sol.y) + hamming, abs=1e-6)
    best, _ = integer_optimum(graph, theta + (1 - 2 * y_star))
    assert sol.objective == pytest.approx(best + y_star.sum(), abs=1e-4)
    # Starting from the optimum, a flip set is only taken when its Hamming gain pays for the
    # theta it loses, and it never gains theta (y_star is the theta optimum).
    loss = float(theta @ y_star - theta @ sol.y)
    assert -1e-6 <= loss <= hamming + 1e-6


def test_loss_augmentation_with_no_margin_flips_every_free_variable():
    # One detection, theta all zero: y = 0 and y = (1, 1, 1) are both optimal; the Hamming term
    # against y_hat = 0 must pick the solution with all three variables on (Hamming 3).
    graph = build_graph(BoxesCam.create(xyz_cam_m=[[0, 1, 10]], hwl_m=[[1.5, 1.6, 4]],
                                        rotation_y_rad=[0.0], cls_name=["Car"]))
    costs = Costs(theta_det=np.zeros(1), theta_link=np.zeros(0), theta_new=0.0, theta_end=0.0)
    for solver in ("lp", "mcf"):
        sol = solve_loss_augmented(graph, costs, np.zeros(3), solver)
        assert sol.y.tolist() == [1, 1, 1] and sol.objective == pytest.approx(3.0)
        heavy = solve_loss_augmented(graph, Costs(np.array([-5.0]), np.zeros(0), 0.0, 0.0),
                                     np.zeros(3), solver)
        assert heavy.y.tolist() == [0, 0, 0] and heavy.objective == pytest.approx(0.0)


@pytest.mark.parametrize("solver", ["lp", "mcf"])
def test_reduced_cost_bounds_how_far_a_cost_can_move(solver):
    graph, costs = random_graph(7, 6, 4, 2)
    sol = solve(graph, costs, solver)
    link = graph.link_slice
    rc = sol.reduced_cost[link]
    off = np.flatnonzero((sol.y[link] == 0) & (rc < -0.05))
    assert len(off)
    for l in off[np.argsort(rc[off])[:5]]:
        theta_link = costs.theta_link.copy()
        theta_link[l] -= 0.9 * rc[l]          # raise the unused link's theta by 90 % of |rc|
        moved = Costs(costs.theta_det, theta_link, costs.theta_new, costs.theta_end)
        # The dual stays feasible and complementary: the old assignment is still optimal.
        assert solve(graph, moved, solver).objective == \
            pytest.approx(float(moved.vector() @ sol.y), abs=1e-5)


def test_bad_costs_and_solver_names_are_refused():
    graph, costs = random_graph(3, 3, 2, 1)
    with pytest.raises(ValueError, match="unknown solver"):
        solve(graph, costs, "simplex")
    with pytest.raises(ValueError, match="variables"):
        solve(graph, Costs(costs.theta_det[:-1], costs.theta_link, 0.0, 0.0))
    with pytest.raises(ValueError, match="NaN"):
        solve(graph, Costs(costs.theta_det * np.nan, costs.theta_link, 0.0, 0.0))
    with pytest.raises(ValueError, match="y_hat"):
        solve_loss_augmented(graph, costs, np.zeros(2))


@pytest.mark.parametrize("solver", ["lp", "mcf"])
def test_an_empty_graph_has_an_empty_solution(solver):
    graph = build_graph(BoxesCam.empty())
    sol = solve(graph, Costs(np.zeros(0), np.zeros(0), -1.0, -1.0), solver)
    assert sol.y.shape == (0,) and sol.objective == 0.0 and sol.solver == solver


@pytest.mark.parametrize("solver", ["lp", "mcf"])
def test_large_costs_survive_integer_scaling(solver):
    graph, costs = random_graph(11, 5, 3, 2)
    big = Costs(costs.theta_det * 1e6, costs.theta_link * 1e6, costs.theta_new * 1e6,
                costs.theta_end * 1e6)
    best, _ = integer_optimum(graph, big.vector())
    assert solve(graph, big, solver).objective == pytest.approx(best, rel=1e-6)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_removing_dominated_links_changes_no_optimum(seed):
    graph, costs = random_graph(seed, 5, 3, 3)
    keep = ~costs.dominated_links()
    full = solve(graph, costs, "mcf")
    pruned = solve(graph.with_links(keep), costs.with_links(keep), "mcf")
    assert pruned.objective == pytest.approx(full.objective, abs=1e-6)
    np.testing.assert_array_equal(pruned.y[graph.det_slice], full.y[graph.det_slice])
    assert not full.y[graph.link_slice][~keep].any()


def test_reduced_costs_can_be_skipped_without_changing_the_solution():
    graph, costs = random_graph(5, 5, 3, 2)
    full = solve(graph, costs, "mcf")
    fast = solve(graph, costs, "mcf", reduced_costs=False)
    np.testing.assert_array_equal(fast.y, full.y)
    assert np.isnan(fast.reduced_cost).all() and not np.isnan(full.reduced_cost).any()


# ------------------------------------------------------------------------- theta beyond the limit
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
