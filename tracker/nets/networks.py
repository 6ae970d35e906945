"""The detection net, the match net and the learned new / end scalars (Frossard & Urtasun).

One model, :class:`TrackingNet`, maps a window's inputs (:mod:`tracker.nets.inputs`) to theta::

    theta_det  (N,)  = DetectionNet(detection features, BEV cells, frontal cells, crop)
    theta_link (L,)  = MatchNet(link geometry, BEV pair, frontal pair, siamese crops)
    theta_new, theta_end: learned scalars

Every net is a sum of branch outputs fused by one linear (fully connected) layer, so each
branch's contribution to theta is an exact additive part (shown by the replay):

- ``geometry``: an MLP (one hidden ReLU layer) plus a linear skip on the standardised
  features (the detection's own features, or the link's :class:`~tracker.features.LinkFeatures`).
- ``bev``: the 180 x 200 BEV occupancy grids. The first fully connected layer of a 0/1 grid is
  the sum of the weight rows of its occupied cells (``nn.EmbeddingBag``, mode sum). For a link,
  W [g_src; g_dst] = W_src g_src + W_dst g_dst, so both terms are computed once per detection
  (the earlier box drawn in the later frame: once per (detection, later frame) pair when poses
  exist) and only added per link, followed by ReLU and two small FC layers (plus a linear
  skip of the first layer). With ``NetConfig(grid_pair="difference")`` both ends share one
  table with opposite signs, W (g_dst - g_src): the first layer is zero for two boxes on the
  same cells, so the branch sees how the boxes differ, not where they are.
- ``frontal``: the same on the 124 x 37 frontal-view grids.
- ``appearance``: a VGG-style trunk (:mod:`tracker.nets.vgg`) on the crop. The detection net
  pools its last stage and applies two FC layers. The match net is siamese (one trunk, shared
  weights) with **skip-pooling**: after every pooling stage k the two feature maps (average
  pooled to at most ``skip_pool_px`` squared cells and scaled to unit length) are multiplied
  elementwise and reduced by a learned weighted sum to one scalar s_k; (s_1..s_K) feed two FC
  layers. The weighted product is computed as ((w_k * F_k[src]) . F_k[dst]): the trunk runs
  per detection, each link costs a dot product of the pooled maps.

Which branches run is decided by the inputs that are present: ``frontal`` needs a projection
matrix, ``appearance`` needs crops (images); ``geometry`` and ``bev`` need boxes only. A
branch also runs only if the model was built with it (:attr:`NetConfig.branches`). The same
code runs in training and tracking; an absent branch adds nothing. Tracking with a model
without the appearance branch runs the same arithmetic in numpy (:mod:`.numpy_net`, which
says why): a change to a torch-free branch here must be made there too (the tests compare).

Shapes: inputs batch over detections / links (several windows are simply concatenated);
outputs are float32 tensors. Initialisation: :mod:`tracker.nets.init`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from tracker.features import LINK_FEATURE_NAMES
from tracker.nets.config import BRANCHES, LAYOUTS, NetConfig
from tracker.nets.init import init_weights
from tracker.nets.inputs import (
    BEV_CELLS,
    FRONTAL_CELLS,
    DetectionInputs,
    LinkInputs,
    Ragged,
)
from tracker.nets.vgg import VggTrunk

#: The default architecture (a frozen dataclass: safe as a default argument).
DEFAULT_CONFIG = NetConfig()

__all__ = ["BRANCHES", "DetectionNet", "MatchNet", "NetConfig", "Theta", "TorchDetections",
           "TorchLinks", "TrackingNet"]

# ----------------------------------------------------------------------- torch inputs
@dataclass(frozen=True, eq=False)
class TorchRagged:
    values: torch.Tensor
    offsets: torch.Tensor

    @classmethod
    def of(cls, ragged: Ragged | None) -> TorchRagged | None:
        if ragged is None:
            return None
        return cls(torch.from_numpy(np.ascontiguousarray(ragged.values, np.int64)),
                   torch.from_numpy(np.ascontiguousarray(ragged.offsets, np.int64)))


@dataclass(frozen=True, eq=False)
class TorchDetections:
    features: torch.Tensor
    bev: TorchRagged | None
    frontal: TorchRagged | None
    crops: torch.Tensor | None

    @classmethod
    def of(cls, inputs: DetectionInputs) -> TorchDetections:
        crops = None if inputs.crops is None else \
            torch.from_numpy(np.ascontiguousarray(inputs.crops)).float() / 255.0
        return cls(torch.from_numpy(np.ascontiguousarray(inputs.features, np.float32)),
                   TorchRagged.of(inputs.bev), TorchRagged.of(inputs.frontal), crops)

    def __len__(self) -> int:
        return len(self.features)


@dataclass(frozen=True, eq=False)
class TorchLinks:
    src: torch.Tensor
    dst: torch.Tensor
    features: torch.Tensor
    bev_src: TorchRagged | None
    bev_src_row: torch.Tensor | None

    @classmethod
    def of(cls, inputs: LinkInputs) -> TorchLinks:
        row = None if inputs.bev_src_row is None else torch.from_numpy(inputs.bev_src_row)
        return cls(torch.from_numpy(inputs.src.astype(np.int64)),
                   torch.from_numpy(inputs.dst.astype(np.int64)),
                   torch.from_numpy(np.ascontiguousarray(inputs.features, np.float32)),
                   TorchRagged.of(inputs.bev_src), row)

    def __len__(self) -> int:
        return len(self.src)


def _bag(table: nn.EmbeddingBag, ragged: TorchRagged) -> torch.Tensor:
    return table(ragged.values, ragged.offsets)


def _grid_table(cells: int, width: int) -> nn.EmbeddingBag:
    return nn.EmbeddingBag(cells, width, mode="sum", include_last_offset=True)


class _Standardise(nn.Module):
    """(x - mean) / std with buffers fitted on training data (:meth:`fit`)."""

    def __init__(self, n: int):
        super().__init__()
        self.register_buffer("mean", torch.zeros(n))
        self.register_buffer("std", torch.ones(n))

    def fit(self, x: np.ndarray) -> None:
        x = np.asarray(x, np.float64)
        self.mean.copy_(torch.from_numpy(x.mean(axis=0)).float())
        self.std.copy_(torch.from_numpy(np.maximum(x.std(axis=0), 1e-3)).float())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std


class _Geometry(nn.Module):
    """MLP + linear skip on standardised features -> (M,) contribution."""

    def __init__(self, n: int, hidden: int):
        super().__init__()
        self.norm = _Standardise(n)
        self.hidden = nn.Linear(n, hidden)
        self.out = nn.Linear(hidden + n, 1, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z = self.norm(x)
        return self.out(torch.cat([torch.relu(self.hidden(z)), z], dim=1)).squeeze(1)


class _GridHead(nn.Module):
    """ReLU(first-layer sum + bias) -> FC -> ReLU, fused with a linear skip of the first layer:
    (M,) contribution. The skip keeps the branch trainable when every ReLU is off (with the
    paper's 1e-3 initialisation the first steps can switch them all off for good)."""

    def __init__(self, width: int):
        super().__init__()
        self.bias = nn.Parameter(torch.zeros(width))
        self.fc = nn.Linear(width, width)
        self.out = nn.Linear(2 * width, 1, bias=False)

    def forward(self, first: torch.Tensor) -> torch.Tensor:
        hidden = torch.relu(self.fc(torch.relu(first + self.bias)))
        return self.out(torch.cat([hidden, first], dim=1)).squeeze(1)


# ------------------------------------------------------------------------------ nets
class DetectionNet(nn.Module):
    """theta_det of every detection as a sum of branch parts (module docstring)."""

    def __init__(self, config: NetConfig):
        super().__init__()
        self.config = config
        has = set(config.branches)
        self.geometry = _Geometry(config.n_det_features, config.hidden) \
            if "geometry" in has else None
        bev, frontal = config.det_has("bev"), config.det_has("frontal")
        self.bev_table = _grid_table(BEV_CELLS, config.grid_hidden) if bev else None
        self.bev_head = _GridHead(config.grid_hidden) if bev else None
        self.frontal_table = _grid_table(FRONTAL_CELLS, config.grid_hidden) if frontal else None
        self.frontal_head = _GridHead(config.grid_hidden) if frontal else None
        if "appearance" in has:
            self.trunk = VggTrunk(LAYOUTS[config.trunk])
            channels = self.trunk.stage_channels[-1]
            self.appearance_fc = nn.Linear(channels, config.hidden)
            self.appearance_out = nn.Linear(config.hidden, 1, bias=False)
        else:
            self.trunk = None
        self.bias = nn.Parameter(torch.zeros(()))

    def forward(self, dets: TorchDetections) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """((N,) theta_det, {branch: (N,) part}); theta_det = sum of the parts."""
        parts: dict[str, torch.Tensor] = {}
        if self.geometry is not None:
            parts["geometry"] = self.geometry(dets.features[:, :self.config.n_det_features])
        if self.bev_table is not None and dets.bev is not None:
            parts["bev"] = self.bev_head(_bag(self.bev_table, dets.bev))
        if self.frontal_table is not None and dets.frontal is not None:
            parts["frontal"] = self.frontal_head(_bag(self.frontal_table, dets.frontal))
        if self.trunk is not None and dets.crops is not None and len(dets):
            pooled = self.trunk(dets.crops)[-1].mean(dim=(2, 3))
            parts["appearance"] = self.appearance_out(
                torch.relu(self.appearance_fc(pooled))).squeeze(1)
        parts["bias"] = self.bias.expand(len(dets))
        return torch.stack(list(parts.values())).sum(0), parts


@dataclass(frozen=True, eq=False)
class DetectionEmbedding:
    """What the match net computes once per detection and combines per link."""

    bev_src: torch.Tensor | None          # (N or P, H): W_src g_src (earlier end)
    bev_dst: torch.Tensor | None          # (N, H): W_dst g_dst (later end)
    frontal_src: torch.Tensor | None
    frontal_dst: torch.Tensor | None
    stages: list[torch.Tensor] = field(default_factory=list)      # (N, D_k) pooled maps
    weighted: list[torch.Tensor] = field(default_factory=list)    # (N, D_k) w_k * maps


class MatchNet(nn.Module):
    """theta_link of every link as a sum of branch parts (module docstring)."""

    def __init__(self, config: NetConfig):
        super().__init__()
        self.config = config
        has = set(config.branches)
        width = config.grid_hidden
        self.geometry = _Geometry(len(LINK_FEATURE_NAMES), config.hidden) \
            if "geometry" in has else None
        # ``difference`` (NetConfig.grid_pair): one table for both ends, no ``*_dst`` table.
        self.difference = config.grid_pair == "difference"
        if "bev" in has:
            self.bev_src = _grid_table(BEV_CELLS, width)
            self.bev_dst = None if self.difference else _grid_table(BEV_CELLS, width)
            self.bev_head = _GridHead(width)
        else:
            self.bev_src = None
        if "frontal" in has:
            self.frontal_src = _grid_table(FRONTAL_CELLS, width)
            self.frontal_dst = None if self.difference else _grid_table(FRONTAL_CELLS, width)
            self.frontal_head = _GridHead(width)
        else:
            self.frontal_src = None
        if "appearance" in has:
            self.trunk = VggTrunk(LAYOUTS[config.trunk])
            sizes = _stage_sizes(config.crop_px, len(self.trunk.stage_channels),
                                 config.skip_pool_px)
            # Start as the plain dot product of the unit-length maps (a cosine similarity).
            self.skip_weights = nn.ParameterList([
                nn.Parameter(torch.ones(c * s * s))
                for c, s in zip(self.trunk.stage_channels, sizes, strict=True)])
            self.stage_px = sizes
            self.appearance_fc = nn.Linear(len(sizes), config.hidden)
            self.appearance_out = nn.Linear(config.hidden, 1, bias=False)
        else:
            self.trunk = None
        self.bias = nn.Parameter(torch.zeros(()))

    def embed(self, dets: TorchDetections, links: TorchLinks | None = None
              ) -> DetectionEmbedding:
        """Per-detection parts (module docstring). ``links.bev_src`` (the earlier ends drawn
        in the later frames) replaces the detections' own cells for the earlier end."""
        bev_src = bev_dst = frontal_src = frontal_dst = None
        if self.bev_src is not None and dets.bev is not None:
            own = dets.bev if links is None or links.bev_src is None else links.bev_src
            bev_src, bev_dst = self._pair(self.bev_src, self.bev_dst, own, dets.bev)
        if self.frontal_src is not None and dets.frontal is not None:
            frontal_src, frontal_dst = self._pair(self.frontal_src, self.frontal_dst,
                                                  dets.frontal, dets.frontal)
        stages, weighted = [], []
        if self.trunk is not None and dets.crops is not None and len(dets):
            for k, out in enumerate(self.trunk(dets.crops)):
                pooled = nn.functional.adaptive_avg_pool2d(out, self.stage_px[k]).flatten(1)
                # Unit length: the weighted product then measures how alike two crops are,
                # not how bright (a night scene's features are smaller everywhere).
                pooled = nn.functional.normalize(pooled, dim=1)
                stages.append(pooled)
                weighted.append(pooled * self.skip_weights[k])
        return DetectionEmbedding(bev_src, bev_dst, frontal_src, frontal_dst, stages, weighted)

    def _pair(self, src_table: nn.EmbeddingBag, dst_table: nn.EmbeddingBag | None,
              earlier: TorchRagged, later: TorchRagged) -> tuple[torch.Tensor, torch.Tensor]:
        """The two first-layer terms of a grid branch, added per link: (W_src g_src,
        W_dst g_dst), or (-W g_src, W g_dst) for ``grid_pair="difference"``."""
        if self.difference:
            return -_bag(src_table, earlier), _bag(src_table, later)
        return _bag(src_table, earlier), _bag(dst_table, later)

    def forward(self, dets: TorchDetections, links: TorchLinks,
                embedding: DetectionEmbedding | None = None
                ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """((L,) theta_link, {branch: (L,) part}); theta_link = sum of the parts."""
        e = self.embed(dets, links) if embedding is None else embedding
        src, dst = links.src, links.dst
        parts: dict[str, torch.Tensor] = {}
        if self.geometry is not None:
            parts["geometry"] = self.geometry(links.features)
        if e.bev_src is not None:
            src_row = src if links.bev_src_row is None else links.bev_src_row
            parts["bev"] = self.bev_head(e.bev_src[src_row] + e.bev_dst[dst])
        if e.frontal_src is not None:
            parts["frontal"] = self.frontal_head(e.frontal_src[src] + e.frontal_dst[dst])
        if e.stages:
            scores = torch.stack([(w[src] * f[dst]).sum(1)
                                  for w, f in zip(e.weighted, e.stages, strict=True)], dim=1)
            parts["appearance"] = self.appearance_out(
                torch.relu(self.appearance_fc(scores))).squeeze(1)
        parts["bias"] = self.bias.expand(len(src))
        return torch.stack(list(parts.values())).sum(0), parts


    @torch.no_grad()
    def scale_(self, factor: float) -> None:
        """Multiply theta_link by ``factor`` (the fusion is linear: scale its output layers)."""
        for module in (self.geometry, getattr(self, "bev_head", None),
                       getattr(self, "frontal_head", None)):
            if module is not None:
                module.out.weight.mul_(factor)
        if self.trunk is not None:
            self.appearance_out.weight.mul_(factor)
        self.bias.mul_(factor)


def _stage_sizes(crop_px: int, n_stages: int, cap: int) -> list[int]:
    return [max(1, min(cap, crop_px >> (k + 1))) for k in range(n_stages)]


@dataclass(frozen=True, eq=False)
class Theta:
    """theta of a (batch of) window(s) as tensors, plus the additive branch parts."""

    det: torch.Tensor
    link: torch.Tensor
    new: torch.Tensor
    end: torch.Tensor
    det_parts: dict[str, torch.Tensor]
    link_parts: dict[str, torch.Tensor]

    def vector(self) -> torch.Tensor:
        """(3N + L,) aligned with y = [det | link | new | end] (:mod:`tracker.graph`)."""
        n = len(self.det)
        return torch.cat([self.det, self.link, self.new.expand(n), self.end.expand(n)])


class TrackingNet(nn.Module):
    """DetectionNet + MatchNet + the new / end scalars: all of theta (module docstring)."""

    def __init__(self, config: NetConfig = DEFAULT_CONFIG,
                 generator: torch.Generator | None = None):
        super().__init__()
        self.config = config
        self.detection = DetectionNet(config)
        self.match = MatchNet(config)
        self.theta_new = nn.Parameter(torch.zeros(()))
        self.theta_end = nn.Parameter(torch.zeros(()))
        init_weights(self, generator if generator is not None
                     else torch.Generator().manual_seed(0))

    def fit_normalisation(self, det_features: np.ndarray, link_features: np.ndarray) -> None:
        """Set the geometry branches' standardisation from training features."""
        if self.detection.geometry is not None:
            self.detection.geometry.norm.fit(det_features[:, :self.config.n_det_features])
        if self.match.geometry is not None:
            self.match.geometry.norm.fit(link_features)

    def forward(self, dets: TorchDetections, links: TorchLinks) -> Theta:
        theta_det, det_parts = self.detection(dets)
        theta_link, link_parts = self.match(dets, links)
        return Theta(theta_det, theta_link, self.theta_new, self.theta_end, det_parts,
                     link_parts)
