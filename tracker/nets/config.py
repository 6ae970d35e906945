"""The networks' architecture description, without torch: :class:`NetConfig`, the branch names
and the appearance trunk layouts.

Kept apart from :mod:`.networks` (torch) so that reading a model file and running its
torch-free branches (:mod:`.numpy_net`) never imports torch.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

from tracker.errors import ConfigError, check_int, check_keys
from tracker.nets.inputs import DEFAULT_CROP_PX, NET_DET_CONTEXT_NAMES, NET_DET_FEATURE_NAMES

BRANCHES = ("geometry", "bev", "frontal", "appearance")
#: How the match net's BEV and frontal-view branches combine a link's two grids
#: (:mod:`.networks`): ``concat``, the paper's FC layer on the concatenation, W_src g_src +
#: W_dst g_dst; ``difference``, one table for both ends, W (g_dst - g_src), zero when the two
#: boxes occupy the same cells.
GRID_PAIRS = ("concat", "difference")
#: The branches :mod:`.numpy_net` computes: a model made of these runs without torch.
TORCH_FREE_BRANCHES = ("geometry", "bev", "frontal")

#: VGG layouts (:mod:`.vgg`): output channel counts and ``"M"`` (2 x 2 max pooling), as in
#: torchvision's ``vgg.cfgs``.
VGG16_LAYOUT: tuple = (64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M",
                       512, 512, 512, "M")
SMALL_LAYOUT: tuple = (16, "M", 32, "M", 48, "M", 64, "M")
LAYOUTS = {"small": SMALL_LAYOUT, "vgg16": VGG16_LAYOUT}
#: Ranges of the sizes (:class:`NetConfig`): the shipped model is 32 wide, the paper's VGG16
#: crops 224 px; the smallest crop survives the small trunk's four 2 x 2 poolings.
MAX_WIDTH = 4096
MIN_CROP_PX = 16
MAX_CROP_PX = 512
MAX_SKIP_POOL_PX = 64


@dataclass(frozen=True)
class NetConfig:
    """Architecture of a :class:`~tracker.nets.TrackingNet`.

    branches:       the branches the model has (a subset of :data:`BRANCHES`; none: the
                    biases alone).
    hidden:         width of the geometry MLPs; 1..:data:`MAX_WIDTH`.
    grid_hidden:    width of the first FC layer of the BEV and frontal-view grids;
                    1..:data:`MAX_WIDTH`.
    trunk:          appearance trunk layout, ``"small"`` or ``"vgg16"`` (:mod:`.vgg`).
    crop_px:        side of the appearance crop (64 for small, 224 for VGG16);
                    :data:`MIN_CROP_PX`..:data:`MAX_CROP_PX`.
    skip_pool_px:   the match net's skip-pooling averages each stage to at most this side;
                    1..:data:`MAX_SKIP_POOL_PX`.
    grid_pair:      how the match net's grid branches combine a link's two grids, one of
                    :data:`GRID_PAIRS`. ``concat`` is the paper's; with it, the branches learn
                    an offset per position that is the same for true and false links (on
                    generated sequences: part means within 0.4 of each other, spread 2-6,
                    against a geometry part 8 apart), which swamps the affinity a threshold
                    reads; ``difference`` can only tell how the two boxes' cells differ.
    det_context:    the detection net's geometry branch also reads the detection's support in
                    the frames around it (:data:`~tracker.nets.inputs.NET_DET_CONTEXT_NAMES`);
                    False in model files written before it existed.
    det_grids:      the detection net has the BEV / frontal-view branches of ``branches``
                    too (False: only the match net does). A detection's own grid is its
                    footprint where it stands, so without LIDAR or images it says where the
                    detection is and nothing more, a position prior; a link's two grids paired
                    by difference do not. True in model files written before it existed.

    The ranges (checked when made: a ConfigError names the setting) keep a model file from
    declaring an architecture whose weights would not fit in memory.
    """

    branches: tuple[str, ...] = BRANCHES
    hidden: int = 32
    grid_hidden: int = 8
    trunk: str = "small"
    crop_px: int = DEFAULT_CROP_PX
    skip_pool_px: int = 4
    grid_pair: str = "concat"
    det_context: bool = False
    det_grids: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.branches, tuple) or not all(isinstance(b, str)
                                                           for b in self.branches):
            raise ConfigError(f"branches must be a list of names (of {', '.join(BRANCHES)}), "
                              f"got {self.branches!r}")
        unknown = set(self.branches) - set(BRANCHES)
        if unknown:
            raise ConfigError(f"unknown branches {sorted(unknown)} (known: "
                              f"{', '.join(BRANCHES)})")
        if len(set(self.branches)) != len(self.branches):
            raise ConfigError(f"branches named twice: {list(self.branches)}")
        if self.grid_pair not in GRID_PAIRS:
            raise ConfigError(f"unknown grid_pair {self.grid_pair!r} (known: "
                              f"{', '.join(GRID_PAIRS)})")
        if self.trunk not in LAYOUTS:
            raise ConfigError(f"unknown trunk {self.trunk!r} (known: {', '.join(LAYOUTS)})")
        check_int("hidden", self.hidden, 1, MAX_WIDTH)
        check_int("grid_hidden", self.grid_hidden, 1, MAX_WIDTH)
        check_int("crop_px", self.crop_px, MIN_CROP_PX, MAX_CROP_PX)
        check_int("skip_pool_px", self.skip_pool_px, 1, MAX_SKIP_POOL_PX)
        for name in ("det_context", "det_grids"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"{name} must be true or false, got {getattr(self, name)!r}")

    @property
    def n_det_features(self) -> int:
        """Columns of the detection features the detection net's geometry branch reads."""
        return len(NET_DET_FEATURE_NAMES) + (len(NET_DET_CONTEXT_NAMES) if self.det_context
                                             else 0)

    def det_has(self, branch: str) -> bool:
        """Whether the detection net has ``branch`` (a grid branch only with ``det_grids``)."""
        return branch in self.branches and (self.det_grids or branch not in ("bev", "frontal"))

    @property
    def torch_free(self) -> bool:
        """True when every branch is in :data:`TORCH_FREE_BRANCHES` (numpy inference)."""
        return set(self.branches) <= set(TORCH_FREE_BRANCHES)

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["branches"] = list(self.branches)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> NetConfig:
        """From :meth:`to_dict`'s form; ConfigError for an unknown key or a bad value."""
        values = check_keys("net_config", data, {f.name for f in fields(cls)})
        branches = values.get("branches", BRANCHES)
        if not isinstance(branches, (list, tuple)):
            raise ConfigError(f"branches must be a list of names, got {branches!r}")
        values["branches"] = tuple(branches)
        return cls(**values)
