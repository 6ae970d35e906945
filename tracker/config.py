"""The tracker's settings: :class:`TrackerConfig`, everything besides the cost model that decides
the output (one frozen dataclass per stage: the graph's gate, the windows and passes, the output
post-processing).

A model file holds the settings chosen with its cost model (:mod:`tracker.model_io`); a run
records :meth:`TrackerConfig.to_dict` beside its outputs (``config.json``, ``metrics.json``,
the recording). The dictionary form nests the stages::

    {"cls": "Car", "solver": "mcf", "window": 0, "overlap": 10, "graph": {...GraphConfig...},
     "two_pass": true, "first_pass_max_gap": 8, "velocity_span": 4, "use_ego_motion": true,
     "min_score": null, "postprocess": {...PostprocessConfig...}}

"Off" has one spelling: ``None`` for a score threshold (``min_score``,
``postprocess.min_track_score``), ``PostprocessConfig()`` for the post-processing.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

from tracker.boxes import MAX_ABS_SCORE
from tracker.classes import TRACKED_CLASSES
from tracker.errors import ConfigError, check_bool, check_int, check_keys, check_number
from tracker.graph import MAX_GAP_FRAMES, GraphConfig
from tracker.postprocess import MAX_SPAN_FRAMES, PostprocessConfig
from tracker.solve import SOLVERS

#: ``window = 0`` (the whole sequence in one solve) applies up to this many frames (the
#: longest KITTI sequence has 1059); longer sequences get windows of LONG_SEQUENCE_WINDOW.
WHOLE_SEQUENCE_MAX_FRAMES = 2000
LONG_SEQUENCE_WINDOW = 500


@dataclass(frozen=True)
class TrackerConfig:
    """Everything besides the cost model that decides the output.

    Every setting has a range, checked when the config is made (from a model file too: a
    ConfigError names the setting). Frames are KITTI's 10 Hz.

    cls:                 class to track (a tracked class of :mod:`tracker.classes`: Car,
                         Pedestrian, Cyclist; any case); other rows are dropped.
    solver:              ``"lp"`` or ``"mcf"``.
    window:              frames per window; 0 = the whole sequence in one solve (windows of
                         :data:`LONG_SEQUENCE_WINDOW` beyond :data:`WHOLE_SEQUENCE_MAX_FRAMES`);
                         0..that maximum (memory grows with the window).
    overlap:             frames shared by consecutive windows; 0..window - 1.
    graph:               candidate-link gating (max_gap > 1 enables skip links;
                         :class:`~tracker.graph.GraphConfig` has the ranges).
    two_pass:            re-solve with constant-velocity link costs from the first pass's tracks.
    first_pass_max_gap:  longest link of the first pass (its graph only feeds velocities; the
                         second pass has ``graph.max_gap`` links, gated on the prediction);
                         1..:data:`~tracker.graph.MAX_GAP_FRAMES`.
    velocity_span:       frames on each side of a detection used for its velocity estimate;
                         1..:data:`~tracker.postprocess.MAX_SPAN_FRAMES`.
    use_ego_motion:      compensate ego-motion with the sequence's oxts poses when present.
    estimate_ego_motion: where a sequence has no oxts, compensate with the ego-motion
                         estimated from its detections (:mod:`tracker.egomotion`); only with
                         ``use_ego_motion``. Off in the shipped models (measured:
                         docs/experiments.md).
    min_score:           detections scoring below this are dropped before building the graph;
                         None keeps every detection; else within
                         +-:data:`~tracker.boxes.MAX_ABS_SCORE`.
    postprocess:         output post-processing (:class:`~tracker.postprocess.PostprocessConfig`;
                         its defaults are off).
    """

    cls: str = "Car"
    solver: str = "mcf"
    window: int = 0
    overlap: int = 10
    graph: GraphConfig = field(default_factory=GraphConfig)
    two_pass: bool = True
    first_pass_max_gap: int = 2
    velocity_span: int = 2
    use_ego_motion: bool = True
    estimate_ego_motion: bool = False
    min_score: float | None = None
    postprocess: PostprocessConfig = field(default_factory=PostprocessConfig)

    def __post_init__(self) -> None:
        """ConfigError (a DataError) naming the setting for a wrong type or range."""
        if not isinstance(self.cls, str) or self.cls.strip().lower() not in TRACKED_CLASSES:
            known = ", ".join(c.name for c in TRACKED_CLASSES.values())
            raise ConfigError(f"cls must be a tracked class ({known}; any case), got "
                              f"{self.cls!r}")
        if self.solver not in SOLVERS:
            raise ConfigError(f"solver must be one of {', '.join(SOLVERS)}, got {self.solver!r}")
        check_int("window", self.window, 0, WHOLE_SEQUENCE_MAX_FRAMES)
        check_int("overlap", self.overlap, 0, WHOLE_SEQUENCE_MAX_FRAMES - 1)
        if self.window and self.overlap >= self.window:
            raise ConfigError(f"need 0 <= overlap < window, got window {self.window}, overlap "
                              f"{self.overlap}")
        if not isinstance(self.graph, GraphConfig):
            raise ConfigError(f"graph must be an object of graph settings, got {self.graph!r}")
        check_bool("two_pass", self.two_pass)
        check_int("first_pass_max_gap", self.first_pass_max_gap, 1, MAX_GAP_FRAMES)
        check_int("velocity_span", self.velocity_span, 1, MAX_SPAN_FRAMES)
        check_bool("use_ego_motion", self.use_ego_motion)
        check_bool("estimate_ego_motion", self.estimate_ego_motion)
        if self.estimate_ego_motion and not self.use_ego_motion:
            raise ConfigError("estimate_ego_motion needs use_ego_motion")
        if self.min_score is not None:
            check_number("min_score", self.min_score, -MAX_ABS_SCORE, maximum=MAX_ABS_SCORE)
        if not isinstance(self.postprocess, PostprocessConfig):
            raise ConfigError(f"postprocess must be an object of post-processing settings, got "
                              f"{self.postprocess!r}")

    def to_dict(self) -> dict[str, Any]:
        """The nested dictionary of the module docstring (JSON-ready)."""
        return asdict(self)

    def without_postprocessing(self) -> TrackerConfig:
        """These settings with the output post-processing off (raw tracks)."""
        return replace(self, postprocess=PostprocessConfig())

    @classmethod
    def from_dict(cls, data: Any) -> TrackerConfig:
        """From :meth:`to_dict`'s form; ConfigError for an unknown key or a bad value."""
        values = check_keys("tracker settings", data, {f.name for f in fields(cls)})
        if "graph" in values:
            values["graph"] = GraphConfig(**check_keys(
                "graph settings", values["graph"], {f.name for f in fields(GraphConfig)}))
        if "postprocess" in values:
            values["postprocess"] = PostprocessConfig.from_dict(values["postprocess"])
        return cls(**values)


def effective_window(config: TrackerConfig, num_frames: int) -> tuple[int, int]:
    """(window, overlap) used for a sequence of ``num_frames``: the config's, except that
    ``window = 0`` beyond :data:`WHOLE_SEQUENCE_MAX_FRAMES` frames becomes
    :data:`LONG_SEQUENCE_WINDOW` (with the config's overlap, at most half of it)."""
    if config.window == 0 and num_frames > WHOLE_SEQUENCE_MAX_FRAMES:
        return LONG_SEQUENCE_WINDOW, min(config.overlap, LONG_SEQUENCE_WINDOW // 2)
    return config.window, config.overlap
