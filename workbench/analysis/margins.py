"""Decision margins: how far a variable's cost must move before the tracker's decision flips.

For a variable i of a window's LP (a detection, link, new or end), the *flip margin* is
``objective(optimum) - objective(best solution with y_i flipped)``: moving theta_i by more than
that against its decision (down for a chosen variable, up for a rejected one) flips it, and
moving it by less changes nothing. The LP reduced cost ``|rc_i|`` (in every
:class:`~tracker.solve.Solution`) is a lower bound on it, equal to it when the optimum is not
degenerate; with the many degenerate optima of a tracking LP it is often 0 for decisions that
are far from flipping, so both are reported and ranked by the exact margin.

Exact margins come from the min-cost-flow view of the LP (:func:`tracker.solve.flow_network`):
the best solution with y_i flipped differs from the optimum by the cheapest cycle through i's
arc in the residual network, and with the reduced costs as (non-negative) arc lengths that cycle
costs ``|rc_i| + d(head -> tail)``, a shortest path found by Dijkstra (scipy). Searches stop at
``limit``: a margin beyond ``|rc_i| + limit`` is reported as +inf (a lower bound is
``|rc_i| + limit``). Checked against re-solving with the variable forced (tests).

Rows of a :class:`DecisionTable` are the detection and link variables of the windows' output
frames (a link belongs to the frame of its later end), on the rebuilt candidate graphs of
:mod:`workbench.analysis.blame` (so dominated links the tracker pruned appear, rejected).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracker.graph import DetectionGraph
from tracker.solve import flow_network
from workbench.analysis.blame import CandidateGraph

#: Search bound for the margins of every decision (the fragile ones are below it).
DECISION_LIMIT = 1.0
#: Search bound for the margins of the error decisions (few searches, so a wide bound).
ERROR_LIMIT = 25.0
_CHUNK = 256


def flip_margins(graph: DetectionGraph, y: np.ndarray, reduced_cost: np.ndarray,
                 variables: np.ndarray, limit: float = ERROR_LIMIT) -> np.ndarray:
    """(K,) exact flip margins of the given variable indices (module docstring), +inf beyond
    ``|rc| + limit``.

    ``y`` and ``reduced_cost``: (3N + L,) an optimal solution and its reduced costs (the
    maximisation's sign, as in :class:`~tracker.solve.Solution`).
    """
    import scipy.sparse as sp
    from scipy.sparse.csgraph import dijkstra

    variables = np.asarray(variables, np.int64)
    out = np.full(len(variables), np.inf)
    if len(variables) == 0 or graph.n_det == 0:
        return out
    tails, heads, n_nodes = flow_network(graph)
    chosen = np.asarray(y) > 0
    rc = np.nan_to_num(np.asarray(reduced_cost, np.float64))
    # Residual arcs: an unused arc forward, a used one backward, each at its reduced cost
    # (>= 0 at an optimum; clipped against the solver's round-off).
    weight = np.maximum(np.where(chosen, rc, -rc), 0.0)
    u = np.where(chosen, heads, tails)
    v = np.where(chosen, tails, heads)
    n_tracks = int(chosen[graph.new_slice].sum())
    extra_u, extra_v = [], []
    if n_tracks < graph.n_det:           # the closing arc sink -> source has room
        extra_u.append(1)
        extra_v.append(0)
    if n_tracks > 0:                     # ... and carries flow (reduced cost 0 both ways)
        extra_u.append(0)
        extra_v.append(1)
    # A tiny floor keeps zero-length arcs in the sparse matrix (scipy drops explicit zeros).
    lengths = np.concatenate([weight, np.zeros(len(extra_u))]) + 1e-12
    matrix = sp.csr_matrix((lengths, (np.concatenate([u, extra_u]),
                                      np.concatenate([v, extra_v]))), shape=(n_nodes, n_nodes))
    # Flipping i uses its residual arc (u_i -> v_i) and returns by a path v_i -> u_i.
    start, target = v[variables], u[variables]
    sources, source_index = np.unique(start, return_inverse=True)
    for c0 in range(0, len(sources), _CHUNK):
        chunk = sources[c0:c0 + _CHUNK]
        dist = dijkstra(matrix, directed=True, indices=chunk, limit=limit)
        rows = np.flatnonzero((source_index >= c0) & (source_index < c0 + len(chunk)))
        out[rows] = weight[variables[rows]] + dist[source_index[rows] - c0, target[rows]]
    return out


@dataclass(frozen=True, eq=False)
class DecisionTable:
    """Every detection and link decision of a sequence's output frames (D rows).

    window: (D,) window index; variable: (D,) index into that window's y; kind: (D,) ``det`` or
    ``link``; frame: (D,) the detection's frame (a link's later end); src, dst: (D,) rows of the
    run's detections (equal for a detection); chosen: (D,) bool; truth: (D,) bool, the value in
    the ground-truth assignment y* (:func:`workbench.analysis.blame.ground_truth_assignment`);
    reduced_cost and margin: (D,) float64 (margin +inf beyond ``|rc| + DECISION_LIMIT``).
    """

    sequence: str
    window: np.ndarray
    variable: np.ndarray
    kind: np.ndarray
    frame: np.ndarray
    src: np.ndarray
    dst: np.ndarray
    chosen: np.ndarray
    truth: np.ndarray
    reduced_cost: np.ndarray
    margin: np.ndarray

    @property
    def correct(self) -> np.ndarray:
        return self.chosen == self.truth

    def __len__(self) -> int:
        return len(self.window)


def decision_table(sequence: str, candidates: list[CandidateGraph],
                   detection_frame: np.ndarray, limit: float = DECISION_LIMIT,
                   with_margins: bool = True) -> DecisionTable:
    """The decisions of every window (rows of its output frames), with their margins (NaN
    without ``with_margins``: the flip margins are a shortest-path search per decision)."""
    parts = []
    for c in candidates:
        g, sol = c.graph, c.baseline
        index = c.detection_index
        lo, hi = c.output_frames
        det_frame = g.detections.frame
        det_keep = np.flatnonzero((det_frame >= lo) & (det_frame < hi))
        link_keep = np.flatnonzero((det_frame[g.link_dst] >= lo) & (det_frame[g.link_dst] < hi))
        variables = np.concatenate([det_keep, g.n_det + link_keep])
        src = np.concatenate([index[det_keep], index[g.link_src[link_keep]]])
        dst = np.concatenate([index[det_keep], index[g.link_dst[link_keep]]])
        is_link = np.r_[np.zeros(len(det_keep), bool), np.ones(len(link_keep), bool)]
        truth = c.target[variables] > 0
        parts.append(dict(
            window=np.full(len(variables), c.window, np.int64), variable=variables,
            kind=np.where(is_link, "link", "det"), frame=detection_frame[dst], src=src,
            dst=dst, chosen=sol.y[variables] > 0, truth=truth,
            reduced_cost=sol.reduced_cost[variables],
            margin=(flip_margins(g, sol.y, sol.reduced_cost, variables, limit)
                    if with_margins else np.full(len(variables), np.nan))))
    if not parts:
        z = np.zeros(0, np.int64)
        return DecisionTable(sequence, z, z, np.zeros(0, "<U4"), z, z, z, z.astype(bool),
                             z.astype(bool), z.astype(float), z.astype(float))
    return DecisionTable(sequence, **{k: np.concatenate([p[k] for p in parts])
                                      for k in parts[0]})


def window_of(candidates: list[CandidateGraph], detection_rows: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
    """(K,) window index and (K,) local detection index of the window that output each
    detection row (-1 for row -1)."""
    rows = np.asarray(detection_rows, np.int64)
    window = np.full(len(rows), -1, np.int64)
    local = np.full(len(rows), -1, np.int64)
    for c in candidates:
        if len(c.detection_index) == 0:         # a window without detections outputs none
            continue
        first = int(c.detection_index[0])
        frames = c.graph.detections.frame
        inside = (rows >= first) & (rows < first + len(c.detection_index))
        pos = np.where(inside, rows - first, 0)
        owned = inside & (frames[pos] >= c.output_frames[0]) & (frames[pos] < c.output_frames[1])
        window[owned], local[owned] = c.window, pos[owned]
    return window, local


def error_margins(candidates: list[CandidateGraph], kind: np.ndarray,
                  detection_row: np.ndarray, limit: float = ERROR_LIMIT
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Margin, reduced cost and the decision behind each of K error events.

    ``detection_row``: (K,) the detection of the event (an FP's track box, an FN's GT box, the
    box where an IDS / FRAG happens), -1 when none (a detector miss, an interpolated box).
    The decision: the detection's own for FP and FN; for IDS and FRAG the chosen link into the
    detection, or its ``new`` when the LP started a trajectory there. Returns (K,) margins (NaN
    without a decision), (K,) reduced costs and (K,) decision names (``det``, ``link``,
    ``new``, or "").
    """
    k = len(kind)
    margin, reduced, decision = np.full(k, np.nan), np.full(k, np.nan), np.full(k, "", "<U4")
    window, local = window_of(candidates, detection_row)
    for c in candidates:
        rows = np.flatnonzero(window == c.window)
        if len(rows) == 0:
            continue
        g, sol = c.graph, c.baseline
        j = local[rows]
        variable = j.copy()                                  # the detection's own y_det
        decision[rows] = "det"
        switch = np.isin(kind[rows], ["IDS", "FRAG"])
        if switch.any():
            chosen_link = np.flatnonzero(sol.y[g.link_slice] > 0)
            incoming = np.full(g.n_det, -1, np.int64)
            incoming[g.link_dst[chosen_link]] = chosen_link
            has_link = incoming[j] >= 0
            variable = np.where(switch & has_link, g.n_det + incoming[j], variable)
            variable = np.where(switch & ~has_link, g.new_slice.start + j, variable)
            decision[rows[switch & has_link]] = "link"
            decision[rows[switch & ~has_link]] = "new"
        margin[rows] = flip_margins(g, sol.y, sol.reduced_cost, variable, limit)
        reduced[rows] = sol.reduced_cost[variable]
    return margin, reduced, decision


class LinkMargins:
    """Flip margins of single links, for the explanations (a few searches per sequence).

    ``margins(src, dst)``: the exact flip margin of the candidate link from detection row
    ``src`` to detection row ``dst`` in the window that output ``dst`` (how far its theta must
    move against its decision before it flips; +inf beyond ``|rc| + limit``), NaN when the
    link is no candidate there.
    """

    def __init__(self, candidates: list[CandidateGraph], limit: float = ERROR_LIMIT):
        self.candidates, self.limit = candidates, limit

    def __call__(self, src: int, dst: int) -> float:
        window, local = window_of(self.candidates, np.array([dst]))
        if window[0] < 0:
            return np.nan
        c = self.candidates[int(window[0])]
        g = c.graph
        local_src = np.flatnonzero(c.detection_index == src)
        if len(local_src) == 0:
            return np.nan
        link = np.flatnonzero((g.link_src == local_src[0]) & (g.link_dst == local[0]))
        if len(link) == 0:
            return np.nan
        return float(flip_margins(g, c.baseline.y, c.baseline.reduced_cost,
                                  np.array([g.n_det + link[0]]), self.limit)[0])
