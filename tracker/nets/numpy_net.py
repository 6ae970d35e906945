"""Inference of the torch-free branches with numpy: the arithmetic of :mod:`.networks`, again.

Why a second backend: a learned model without an appearance branch (the shipped Car model has
geometry branches only) is a few small matrix products per window, but importing torch takes
1.2-2.4 s on a CPU machine, ten times the whole tracking of a short sequence, and would make
torch (the ``learn`` extra) a dependency of tracking. So :class:`~tracker.costs.learned.
LearnedCostModel` runs such a model with :class:`NumpyTrackingNet`, built from the same state
dict (names and shapes: :func:`state_shapes`); torch is imported only for the appearance
branches (convolutions) and for training. The torch modules in :mod:`.networks` remain the
definition used for training; this module computes the same functions in float32 (layer by
layer; an output layer on a concatenation [a; b] is computed as W_a a + W_b b without the copy,
so sums may round differently in the last bit), adds the parts in the same order, and
``tests/tracker/test_learn_numpy.py`` checks the two give the same theta and the same branch
parts on random nets of every torch-free branch combination and on the shipped model. A change
to the architecture in :mod:`.networks` must be made here too; those tests fail otherwise.

The branches (module docstring of :mod:`.networks`), per row of N detections / L links:

- ``geometry``: z = (x - mean) / std; part = W_out [ReLU(W_h z + b_h); z].
- ``bev`` / ``frontal``: first = sum of the table rows of the occupied cells (the first FC
  layer on the 0/1 grid, :func:`bag_sum`); for a link, first = W_src g_src + W_dst g_dst
  (``grid_pair="difference"``: W g_dst - W g_src, one table) with each term computed once per
  detection (BEV: once per (earlier detection, later frame) pair
  when the links carry ego-compensated cells); part = W_out [ReLU(W_fc ReLU(first + b) + b_fc);
  first].
- ``bias``: a learned scalar per net; theta = sum of the parts; theta_new / theta_end scalars.

Inputs: :class:`~tracker.nets.inputs.DetectionInputs` and :class:`~tracker.nets.inputs.
LinkInputs` (numpy). Outputs: :class:`ThetaArrays` of float32 arrays.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from tracker.features import LINK_FEATURE_NAMES
from tracker.nets.config import TORCH_FREE_BRANCHES, NetConfig
from tracker.nets.inputs import (
    BEV_CELLS,
    FRONTAL_CELLS,
    DetectionInputs,
    LinkInputs,
    Ragged,
)

#: Grid branches: (branch, number of cells, detection-net table, match-net tables).
_GRIDS = (("bev", BEV_CELLS, "bev_table", ("bev_src", "bev_dst")),
          ("frontal", FRONTAL_CELLS, "frontal_table", ("frontal_src", "frontal_dst")))


def state_shapes(config: NetConfig) -> dict[str, tuple[int, ...]]:
    """Names and shapes of the state dict of a torch-free :class:`~tracker.nets.TrackingNet`
    with ``config`` (the same as ``TrackingNet(config).state_dict()``; checked by the tests).

    ValueError for a config with an appearance branch (not computed here).
    """
    if not config.torch_free:
        raise ValueError(f"branches {list(config.branches)}: numpy inference computes only "
                         f"{', '.join(TORCH_FREE_BRANCHES)}")
    shapes: dict[str, tuple[int, ...]] = {"theta_new": (), "theta_end": ()}
    has = set(config.branches)
    width = config.grid_hidden
    for net, n_features in (("detection", config.n_det_features),
                            ("match", len(LINK_FEATURE_NAMES))):
        shapes[f"{net}.bias"] = ()
        if "geometry" in has:
            g = f"{net}.geometry"
            shapes |= {f"{g}.norm.mean": (n_features,), f"{g}.norm.std": (n_features,),
                       f"{g}.hidden.weight": (config.hidden, n_features),
                       f"{g}.hidden.bias": (config.hidden,),
                       f"{g}.out.weight": (1, config.hidden + n_features)}
        for branch, cells, det_table, match_tables in _GRIDS:
            if not (config.det_has(branch) if net == "detection" else branch in has):
                continue
            tables = match_tables[:1] if config.grid_pair == "difference" else match_tables
            for table in ((det_table,) if net == "detection" else tables):
                shapes[f"{net}.{table}.weight"] = (cells, width)
            head = f"{net}.{branch}_head"
            shapes |= {f"{head}.bias": (width,), f"{head}.fc.weight": (width, width),
                       f"{head}.fc.bias": (width,), f"{head}.out.weight": (1, 2 * width)}
    return shapes


@dataclass(frozen=True, eq=False)
class ThetaArrays:
    """theta of a window as numpy arrays (the numpy twin of :class:`~tracker.nets.Theta`).

    det (N,) and link (L,) float32; new / end floats; det_parts / link_parts: {branch: (N,) or
    (L,) float32}, in the order the nets add them (geometry, bev, frontal, appearance, bias),
    summing to det / link.
    """

    det: np.ndarray
    link: np.ndarray
    new: float
    end: float
    det_parts: dict[str, np.ndarray]
    link_parts: dict[str, np.ndarray]


def bag_sum(table: np.ndarray, ragged: Ragged) -> np.ndarray:
    """(len(ragged), H) float32: per list, the sum of the rows of ``table`` (C, H) it names
    (``nn.EmbeddingBag(mode="sum")``; an empty list gives zeros)."""
    out = np.zeros((len(ragged), table.shape[1]), np.float32)
    if len(ragged.values) == 0:
        return out
    counts = np.diff(ragged.offsets)
    nonempty = counts > 0
    # reduceat sums rows[start_i : start_{i+1}]: with the empty lists left out the non-empty
    # starts increase strictly and each segment ends where the next non-empty one begins.
    out[nonempty] = np.add.reduceat(table[ragged.values], ragged.offsets[:-1][nonempty], axis=0)
    return out


#: Rows per block of the MLPs (:func:`_by_row_blocks`): the (4096, 32) float32 hidden layer,
#: 512 kB, stays in cache.
ROW_BLOCK = 4096


def _by_row_blocks(block: Callable[[np.ndarray], np.ndarray], x: np.ndarray) -> np.ndarray:
    """(M,) float32: ``block`` (rows -> one value per row) applied to ``x`` ROW_BLOCK rows at a
    time, on one BLAS thread. Why one thread: a window has up to ~2 x 10^5 links, and a
    (M, 10) @ (10, 32) product over many of them is split by OpenBLAS over its threads; on a
    2-core machine shared with other work those threads made it 5-8x slower than one thread
    (measured: 76 ms against 10 ms for 350 000 rows; 2048-row blocks, 1.2 s). The commands
    limit BLAS to one thread already (:mod:`tracker.cli.common`); the net does so itself
    (:func:`_one_blas_thread`, 14 us a call) for any other caller. Why blocks: the hidden layer
    of a block stays in cache, and the loop costs a Python step per block (512-row blocks
    cost the tracker ~20 ms more on the train split)."""
    out = np.empty(len(x), np.float32)
    with _one_blas_thread():
        for start in range(0, len(x), ROW_BLOCK):
            out[start:start + ROW_BLOCK] = block(x[start:start + ROW_BLOCK])
    return out


def _one_blas_thread():
    """A context in which BLAS uses one thread (:func:`_threadpools`' BLAS pools limited)."""
    return _threadpools().limit(limits=1, user_api="blas")


@functools.cache
def _threadpools():
    """threadpoolctl's controller, made once per process (it lists the loaded libraries, ~1 ms)."""
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


def _fused_out(hidden: np.ndarray, skip: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """(M,) W [hidden; skip] for the (1, H + S) output layer, as W_h hidden + W_s skip: the
    same sum without building the (M, H + S) concatenation (a copy of every row; a third of
    the geometry branch's time on a window's 10^5 links)."""
    h = hidden.shape[1]
    return hidden @ weight[0, :h] + skip @ weight[0, h:]


def _sum_parts(parts: dict[str, np.ndarray]) -> np.ndarray:
    return np.stack(list(parts.values())).sum(0, dtype=np.float32)


class NumpyTrackingNet:
    """The forward pass of a torch-free :class:`~tracker.nets.TrackingNet` (module docstring).

    ``state``: the net's state dict as arrays (names and shapes :func:`state_shapes`, any
    float dtype; kept as float32 copies). ValueError naming the first misfit.
    """

    def __init__(self, config: NetConfig, state: Mapping[str, np.ndarray]):
        expected = state_shapes(config)
        missing = sorted(set(expected) - set(state))
        unexpected = sorted(set(state) - set(expected))
        if missing or unexpected:
            raise ValueError(f"state dict does not fit the branches {list(config.branches)}: "
                             f"missing {missing}, unexpected {unexpected}")
        weights = {}
        for name, shape in expected.items():
            array = np.asarray(state[name])
            if array.shape != shape:
                raise ValueError(f"{name}: shape {array.shape}, the architecture has {shape}")
            if not np.issubdtype(array.dtype, np.floating):
                raise ValueError(f"{name}: dtype {array.dtype}, expected floats")
            weights[name] = np.array(array, np.float32)          # a contiguous copy
        self.config = config
        self.weights = weights

    @property
    def theta_new(self) -> float:
        return float(self.weights["theta_new"])

    @property
    def theta_end(self) -> float:
        return float(self.weights["theta_end"])

    def __call__(self, dets: DetectionInputs, links: LinkInputs) -> ThetaArrays:
        """theta of a window (or of windows concatenated, as in training)."""
        theta_det, det_parts = self.detection(dets)
        theta_link, link_parts = self.match(dets, links)
        return ThetaArrays(theta_det, theta_link, self.theta_new, self.theta_end, det_parts,
                           link_parts)

    # ---------------------------------------------------------------------- layers
    def _geometry(self, prefix: str, x: np.ndarray) -> np.ndarray:
        w = self.weights
        z = np.asarray(x, np.float32) - w[f"{prefix}.norm.mean"]
        z /= w[f"{prefix}.norm.std"]
        hidden_weight, hidden_bias = w[f"{prefix}.hidden.weight"].T, w[f"{prefix}.hidden.bias"]
        out_weight = w[f"{prefix}.out.weight"]

        def block(zb: np.ndarray) -> np.ndarray:
            hidden = zb @ hidden_weight
            hidden += hidden_bias
            return _fused_out(np.maximum(hidden, np.float32(0), out=hidden), zb, out_weight)

        return _by_row_blocks(block, z)

    def _grid_head(self, prefix: str, first: np.ndarray) -> np.ndarray:
        w = self.weights
        bias, fc_weight, fc_bias = w[f"{prefix}.bias"], w[f"{prefix}.fc.weight"].T, \
            w[f"{prefix}.fc.bias"]
        out_weight = w[f"{prefix}.out.weight"]

        def block(fb: np.ndarray) -> np.ndarray:
            hidden = np.maximum(fb + bias, np.float32(0)) @ fc_weight
            hidden += fc_bias
            return _fused_out(np.maximum(hidden, np.float32(0), out=hidden), fb, out_weight)

        return _by_row_blocks(block, first)

    def _pair(self, branch: str, earlier: Ragged, later: Ragged
              ) -> tuple[np.ndarray, np.ndarray]:
        """The match net's two first-layer terms of a grid branch: (W_src g_src, W_dst g_dst),
        or (-W g_src, W g_dst) for ``grid_pair="difference"`` (one table)."""
        src_table = self.weights[f"match.{branch}_src.weight"]
        if self.config.grid_pair == "difference":
            return -bag_sum(src_table, earlier), bag_sum(src_table, later)
        return bag_sum(src_table, earlier), bag_sum(self.weights[f"match.{branch}_dst.weight"],
                                                    later)

    # ------------------------------------------------------------------------ nets
    def detection(self, dets: DetectionInputs) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """((N,) theta_det, {branch: (N,) part}): the detection net."""
        has = set(self.config.branches)
        parts: dict[str, np.ndarray] = {}
        if "geometry" in has:
            parts["geometry"] = self._geometry("detection.geometry",
                                               dets.features[:, :self.config.n_det_features])
        for branch, _, table, _ in _GRIDS:
            cells = getattr(dets, branch)
            if self.config.det_has(branch) and cells is not None:
                first = bag_sum(self.weights[f"detection.{table}.weight"], cells)
                parts[branch] = self._grid_head(f"detection.{branch}_head", first)
        parts["bias"] = np.full(len(dets), self.weights["detection.bias"], np.float32)
        return _sum_parts(parts), parts

    def match(self, dets: DetectionInputs, links: LinkInputs
              ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """((L,) theta_link, {branch: (L,) part}): the match net."""
        has = set(self.config.branches)
        w = self.weights
        src, dst = links.src, links.dst
        parts: dict[str, np.ndarray] = {}
        if "geometry" in has:
            parts["geometry"] = self._geometry("match.geometry", links.features)
        if "bev" in has and dets.bev is not None:
            # The earlier end drawn in the later frame (ego motion), when the links carry it.
            earlier = dets.bev if links.bev_src is None else links.bev_src
            src_row = src if links.bev_src_row is None else links.bev_src_row
            src_first, dst_first = self._pair("bev", earlier, dets.bev)
            parts["bev"] = self._grid_head("match.bev_head",
                                           src_first[src_row] + dst_first[dst])
        if "frontal" in has and dets.frontal is not None:
            src_first, dst_first = self._pair("frontal", dets.frontal, dets.frontal)
            parts["frontal"] = self._grid_head("match.frontal_head",
                                               src_first[src] + dst_first[dst])
        parts["bias"] = np.full(len(src), w["match.bias"], np.float32)
        return _sum_parts(parts), parts
