"""Model files: a cost model plus the tracker settings chosen with it, and the shipped defaults.

Two kinds, told apart by their content (not their name):

- a spatial model file is JSON::

    {"cost_model": {...SpatialCostModel fields...}, "tracker": {...TrackerConfig...},
     "notes": {...how it was made...}}

  (the tracker part and the notes are optional);
- a learned model file is a numpy ``.npz`` archive (:mod:`tracker.costs.learned`), read with
  ``np.load(allow_pickle=False)`` and run in numpy unless it has appearance branches (then
  torch is imported).

Anything else is "not a model file", one line naming it: a pickle (a torch ``.pt`` included:
pickles are never loaded), other binary data, text that is not JSON or nests too deep
(:func:`tracker.textfile.parse_json`). Every setting has a range, checked when the file is read
(:class:`~tracker.config.TrackerConfig`, :class:`~tracker.graph.GraphConfig`,
:class:`~tracker.costs.SpatialCostModel`, :class:`~tracker.nets.NetConfig`), so a model file
can never make the tracker do something absurd (``extend_start_frames: 1000000`` extrapolated
every track over the whole sequence).

The shipped defaults are listed per class in :mod:`tracker.classes`: the learned model when
one is shipped for the class, else the spatial one. :func:`choose_model` is the one place
that picks the default and falls back to the spatial model, saying why, when the learned
model's inputs are missing (or it cannot be read: e.g. it needs torch and torch is not
installed).
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from tracker.boxes import BoxesCam
from tracker.classes import tracked_class
from tracker.config import TrackerConfig
from tracker.costs import CostModel, SequenceSensors, SpatialCostModel
from tracker.errors import DataError, check_keys
from tracker.textfile import iter_lines, parse_json

PICKLE_PROTOCOL = 0x80                # the first byte of a pickle of protocol 2 and later


def default_model_path(cls: str, learned: bool = True) -> Path | None:
    """The shipped model file of a class (any case): the learned one when shipped and
    ``learned``, else the spatial one; None when none is shipped for it."""
    try:
        tracked = tracked_class(cls)
    except ValueError:
        return None
    path = tracked.learned_model_path if learned else None
    if path is not None and path.is_file():
        return path
    path = tracked.spatial_model_path
    return path if path.is_file() else None


def _is_binary(path: Path) -> bool:
    """True for a file that is neither text nor a zip archive (a NUL or a byte >= 0x80 that
    does not decode as UTF-8 in its first kilobyte)."""
    with open(path, "rb") as f:
        head = f.read(1024)
    try:
        head.decode("utf-8")
    except UnicodeDecodeError as exc:
        return exc.start < len(head) - 4        # not a multi-byte character cut at the end
    return b"\0" in head


def is_learned_file(path: str | Path) -> bool:
    """True for a zip archive: a learned model file (or a stranger that
    :func:`~tracker.costs.learned.read_learned_file` refuses, naming it)."""
    from tracker.costs.learned import ZIP_MAGIC

    with open(path, "rb") as f:
        return f.read(4) == ZIP_MAGIC


def load_model(path: str | Path) -> tuple[CostModel, TrackerConfig | None]:
    """Read a model file: (cost model, tracker settings or None). DataError naming the file."""
    path = Path(path)
    if path.is_dir() and (path / "model.npz").is_file():
        raise DataError(f"{path}: a folder, expected a model file (a training run? its model "
                        f"is {path / 'model.npz'})")
    if path.is_file() and is_learned_file(path):
        from tracker.costs.learned import load_learned_model

        model, tracker = load_learned_model(path)
        try:
            return model, TrackerConfig.from_dict(tracker) if tracker else None
        except (ValueError, TypeError) as exc:
            raise DataError(f"{path}: invalid tracker settings ({exc})") from None
    if path.is_file() and _is_binary(path):
        with open(path, "rb") as f:
            pickled = f.read(1) == bytes([PICKLE_PROTOCOL])
        what = "a pickle, which is never loaded" if pickled else "binary data"
        raise DataError(f"{path}: not a model file: {what} (model files are .npz archives or "
                        f"JSON)")
    text = "\n".join(line for _, line in iter_lines(path, "model file"))
    data = parse_json(text, path, "JSON")
    if not isinstance(data, dict):
        raise DataError(f"{path}: not a valid model file (expected an object {{...}}, got "
                        f"{type(data).__name__})")
    try:
        if "cost_model" in data:
            check_keys("model file", data, {"cost_model", "tracker", "notes"})
            model = SpatialCostModel.from_dict(data["cost_model"])
        else:                       # a bare cost model
            model = SpatialCostModel.from_dict(data)
        config = TrackerConfig.from_dict(data["tracker"]) if data.get("tracker") is not None \
            else None
    except (ValueError, TypeError) as exc:      # ConfigError, or a field of the wrong type
        raise DataError(f"{path}: not a valid model file: {exc}") from None
    return model, config


def is_model_file(path: str | Path) -> bool:
    """Whether ``path`` is a spatial model file (JSON with ``cost_model`` and ``tracker``),
    the kind of file ``python -m tracker.fit`` may replace."""
    try:
        data = parse_json(Path(path).read_text(), path)
    except (OSError, ValueError):           # DataError and UnicodeDecodeError are ValueErrors
        return False
    return isinstance(data, dict) and {"cost_model", "tracker"} <= set(data)


def save_model(path: str | Path, model: SpatialCostModel, config: TrackerConfig,
               notes: dict[str, Any] | None = None) -> None:
    """Write a spatial model file (folders created; whole or absent: temporary file + rename)."""
    from tracker.outputs import write_file_atomically

    data = {"cost_model": model.to_dict(), "tracker": config.to_dict()}
    if notes:
        data["notes"] = notes
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_file_atomically(path, json.dumps(data, indent=2) + "\n")


@dataclass(frozen=True, eq=False)
class ModelChoice:
    """The cost model a command runs: model, its tracker settings, its file, and a note
    (None, or why the default learned model was not used)."""

    model: CostModel
    config: TrackerConfig | None
    path: Path | None
    note: str | None = None


def choose_model(cls: str, path: str | Path | None = None,
                 detections: BoxesCam | None = None,
                 sensors: SequenceSensors | None = None) -> ModelChoice:
    """The model a command uses: ``path`` when given, else the class's shipped default.

    The default is the learned model when one is shipped; it falls back to the shipped spatial
    model (with a note saying why) when it cannot be read or the data lack the learned model's
    inputs (:meth:`LearnedCostModel.missing_inputs` on ``detections`` / ``sensors``). Without a
    shipped model at all: the untuned :class:`SpatialCostModel` defaults, with a note.
    """
    if path is not None:
        model, config = load_model(path)
        return ModelChoice(model, config, Path(path))
    learned = default_model_path(cls, learned=True)
    spatial = default_model_path(cls, learned=False)
    note = None
    if learned is not None and learned != spatial:
        try:
            model, config = load_model(learned)
        except DataError as exc:
            note = f"shipped learned model unusable ({exc}); using the spatial model"
        else:
            missing = model.missing_inputs(detections, sensors) \
                if detections is not None else []
            if not missing:
                return ModelChoice(model, config, learned)
            note = (f"the learned model needs {', '.join(missing)}, which the data lack; "
                    f"using the spatial model")
    if spatial is None:
        return ModelChoice(SpatialCostModel(), None, None,
                           f"no fitted model for class {cls}; using untuned defaults")
    model, config = load_model(spatial)
    return ModelChoice(model, config, spatial, note)


def tracker_settings(cls: str, model: str | Path | None, overrides: dict[str, Any],
                     first: Any = None) -> tuple[CostModel, TrackerConfig, Path | None]:
    """The cost model, the effective :class:`~tracker.config.TrackerConfig` and the model path
    that ``python -m tracker.track`` uses (``workbench.batch`` uses the same, so their result
    files are the same to the byte).

    ``cls``: the KITTI class name; ``model``: a model file (None: the class's shipped model,
    :func:`choose_model`: the learned one when the data have its inputs, judged on ``first``,
    the run's first :class:`~tracker.sequence.Sequence`; else the spatial one, or the untuned
    defaults; a note on stderr says which when it falls back); ``overrides``: settings
    (``solver``, ``window``, ``overlap``) that replace the model file's, None values ignored.
    A bad setting is a DataError.
    """
    detections = sensors = None
    if first is not None:
        detections = first.detections.of_class(cls)
        sensors = SequenceSensors.from_sequence(first)
    choice = choose_model(cls, model, detections, sensors)
    if choice.note:
        print(f"note: {choice.note}", file=sys.stderr)
    config = choice.config or TrackerConfig()
    given = {name: value for name, value in overrides.items() if value is not None}
    try:
        config = replace(config, cls=cls)
    except ValueError as exc:
        raise DataError(str(exc)) from None
    try:
        config = replace(config, **given)
    except ValueError as exc:
        options = " ".join(f"--{name} {value}" for name, value in given.items())
        raise DataError(f"{options}: {exc}") from None
    return choice.model, config, choice.path
