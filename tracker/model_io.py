"""Model files (a cost model plus the tracker settings chosen with it), the shipped models, and
which model a run uses.

Two kinds of file, told apart by their content (not their name):

- a spatial model file is JSON::

    {"cost_model": {...SpatialCostModel fields...}, "tracker": {...TrackerConfig...},
     "training_data": {...TrainingData...}, "notes": {...how it was made...}}

  (the tracker part, the training data and the notes are optional);
- a learned model file is a numpy ``.npz`` archive (:mod:`tracker.costs.learned`), read with
  ``np.load(allow_pickle=False)`` and run in numpy unless it has appearance branches (then
  torch is imported).

Anything else is "not a model file", one line naming it: a pickle (a torch ``.pt`` included:
pickles are never loaded), other binary data, text that is not JSON or nests too deep
(:func:`tracker.textfile.parse_json`). Every setting has a range, checked when the file is read
(:class:`~tracker.config.TrackerConfig`, :class:`~tracker.graph.GraphConfig`,
:class:`~tracker.costs.SpatialCostModel`, :class:`~tracker.nets.NetConfig`,
:class:`~tracker.domain.TrainingData`), so a model file can never make the tracker do something
absurd (``extend_start_frames: 1000000`` extrapolated every track over the whole sequence).

**Which model runs** (:func:`choose_model`, the one place; ``tracker.track``, the batch, the
replay and the report use it). ``--model`` forces a file. Otherwise the shipped models are the
files in ``tracker/models/`` (:func:`shipped_models`): each records in its ``training_data``
the class and the detector it was trained on, so a model for another detector is added by
dropping its file there. The choice for detections of detector D (:func:`tracker.domain.
detector_name`: the folder ``detections/D/CLASS``):

1. the shipped models of the class trained on D's detections, if any: "the shipped Car model
   for pointrcnn detections";
2. else the class's defaults of :mod:`tracker.classes` (no shipped model knows D): "no shipped
   Car model was trained on other detections; the class's default";

learned before spatial in both, the learned one only when the data have its inputs
(:meth:`LearnedCostModel.missing_inputs`) and it can be read; the reason says why it fell back.
Then :func:`check_model_domain` checks the run's detections against what the chosen (or
given) model was trained on (:mod:`tracker.domain`) and gives the one warning line when they
do not fit. The sample world's detector is ``sim``: its detections get
``learned_car_sim.npz``, trained on a generated world (``tracker/models/learned_car_sim.md``);
KITTI's ``learned_car.npz`` given with ``--model`` fits them too (the detector is calibrated to
PointRCNN; :mod:`tracker.domain` has the figures).
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from tracker import classes
from tracker.boxes import BoxesCam
from tracker.classes import tracked_class
from tracker.config import TrackerConfig
from tracker.costs import CostModel, SequenceSensors, SpatialCostModel
from tracker.domain import (
    DomainCheck,
    TrainingData,
    check_domain,
    detection_sample,
    detector_name,
)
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
    data = _json_model(path)
    try:
        if "cost_model" in data:
            check_keys("model file", data, {"cost_model", "tracker", "training_data", "notes"})
            model = SpatialCostModel.from_dict(data["cost_model"])
        else:                       # a bare cost model
            model = SpatialCostModel.from_dict(data)
        config = TrackerConfig.from_dict(data["tracker"]) if data.get("tracker") is not None \
            else None
    except (ValueError, TypeError) as exc:      # ConfigError, or a field of the wrong type
        raise DataError(f"{path}: not a valid model file: {exc}") from None
    return model, config


def _json_model(path: Path) -> dict[str, Any]:
    text = "\n".join(line for _, line in iter_lines(path, "model file"))
    data = parse_json(text, path, "JSON")
    if not isinstance(data, dict):
        raise DataError(f"{path}: not a valid model file (expected an object {{...}}, got "
                        f"{type(data).__name__})")
    return data


def read_training_data(path: str | Path) -> TrainingData | None:
    """What a model file says it was trained on (None: it does not say); DataError naming the
    file for a bad record. Reads a learned file's header only, not its weights."""
    path = Path(path)
    if is_learned_file(path):
        from tracker.costs.learned import read_learned_header

        record = read_learned_header(path).get("training_data")
    else:
        record = _json_model(path).get("training_data")
    try:
        return TrainingData.from_dict(record) if record is not None else None
    except ValueError as exc:
        raise DataError(f"{path}: invalid training_data ({exc})") from None


def is_model_file(path: str | Path) -> bool:
    """Whether ``path`` is a spatial model file (JSON with ``cost_model`` and ``tracker``),
    the kind of file ``python -m tracker.fit`` may replace."""
    try:
        data = parse_json(Path(path).read_text(), path)
    except (OSError, ValueError):           # DataError and UnicodeDecodeError are ValueErrors
        return False
    return isinstance(data, dict) and {"cost_model", "tracker"} <= set(data)


def save_model(path: str | Path, model: SpatialCostModel, config: TrackerConfig,
               notes: dict[str, Any] | None = None, training: TrainingData | None = None
               ) -> None:
    """Write a spatial model file (folders created; whole or absent: temporary file + rename)."""
    from tracker.outputs import write_file_atomically

    data = {"cost_model": model.to_dict(), "tracker": config.to_dict()}
    if training is not None:
        data["training_data"] = training.to_dict()
    if notes:
        data["notes"] = notes
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_file_atomically(path, json.dumps(data, indent=2) + "\n")


@dataclass(frozen=True)
class ShippedModel:
    """A model file of ``tracker/models/`` and what it was trained on."""

    path: Path
    training: TrainingData


def shipped_models(cls: str) -> list[ShippedModel]:
    """The shipped models of class ``cls`` (any case) that record their training data, in
    preference order: the class table's learned, then spatial default, then the others by
    kind (learned first) and name. A file that cannot be read is left out (the class's
    defaults, when chosen, say why they cannot run)."""
    try:
        tracked = tracked_class(cls)
    except ValueError:
        return []
    defaults = [tracked.learned_model, tracked.spatial_model]
    found = []
    folder = classes.MODELS_DIR           # read when called: a test may point it elsewhere
    for path in sorted([*folder.glob("*.npz"), *folder.glob("*.json")]):
        try:
            training = read_training_data(path)
        except (DataError, OSError):
            continue
        if training is not None and training.cls.lower() == tracked.key:
            rank = defaults.index(path.name) if path.name in defaults else len(defaults)
            found.append((rank, path.suffix != ".npz", path.name, ShippedModel(path, training)))
    return [entry[-1] for entry in sorted(found, key=lambda e: e[:3])]


@dataclass(frozen=True, eq=False)
class ModelChoice:
    """The cost model a command runs: the model, the tracker settings of its file (None: the
    defaults), its file (None: the untuned defaults), why it was chosen (``reason``, words)
    and what it was trained on (``training``, None when the file does not say)."""

    model: CostModel
    config: TrackerConfig | None
    path: Path | None
    reason: str
    training: TrainingData | None = None

    @property
    def name(self) -> str:
        """The model file's name, or ``untuned defaults``."""
        return self.path.name if self.path is not None else "untuned defaults"

    def line(self) -> str:
        """``model NAME: REASON (trained on ...)``: which model ran and why, in one line; a
        learned model's name is followed by its backend, ``(numpy inference)`` or ``(torch
        inference)`` (:class:`~tracker.costs.learned.LearnedCostModel`)."""
        trained = f" (trained on {self.training.describe()})" if self.training is not None \
            else ""
        backend = getattr(self.model, "backend", None)
        on = f" ({backend} inference)" if backend else ""
        return f"model {self.name}{on}: {self.reason}{trained}"


def choose_model(cls: str, path: str | Path | None = None,
                 detections: BoxesCam | None = None, sensors: SequenceSensors | None = None,
                 detector: str | None = None) -> ModelChoice:
    """The model a command uses: ``path`` when given, else the shipped model for the
    detections (module docstring). ``detections`` / ``sensors``: the run's first sequence's
    detections of the class and its sensors, to judge whether the data have a learned model's
    inputs (None: assumed); ``detector``: :func:`~tracker.domain.detector_name` of their
    folder (None: unknown, the class's default)."""
    if path is not None:
        model, config = load_model(path)
        return ModelChoice(model, config, Path(path), "given with --model",
                           read_training_data(path))
    matching = [m.path for m in shipped_models(cls) if m.training.detector == detector]
    if matching:
        reason = f"the shipped {cls} model for {detector} detections"
        candidates = matching
    else:
        reason = (f"no shipped {cls} model was trained on {detector} detections; the class's "
                  f"default" if detector else "the class's default")
        candidates = [p for p in (default_model_path(cls, learned=True),
                                  default_model_path(cls, learned=False)) if p is not None]
        candidates = list(dict.fromkeys(candidates))
    for i, candidate in enumerate(candidates):
        last = i == len(candidates) - 1
        instead = "" if last else f"using the {_kind(candidates[i + 1])} model " \
            f"{candidates[i + 1].name}"
        try:
            model, config = load_model(candidate)
        except DataError as exc:
            if last:
                raise
            reason += f"; the {_kind(candidate)} model is unusable ({exc}); {instead}"
            continue
        missing = model.missing_inputs(detections, sensors) if detections is not None else []
        if missing and not last:
            reason += (f"; the {_kind(candidate)} model needs {', '.join(missing)}, which the "
                       f"data lack; {instead}")
            continue
        return ModelChoice(model, config, candidate, reason, read_training_data(candidate))
    return ModelChoice(SpatialCostModel(), None, None,
                       f"no fitted model for class {cls}; untuned defaults")


def _kind(path: Path) -> str:
    return "learned" if path.suffix == ".npz" else "spatial"


def effective_config(choice: ModelChoice, cls: str, overrides: dict[str, Any]
                     ) -> TrackerConfig:
    """The settings a run tracks with: the chosen model file's (or the defaults), for class
    ``cls``, with ``overrides`` (``solver``, ``window``, ``overlap``; None values ignored)
    replacing the file's. A bad setting is a DataError naming the options."""
    config = choice.config or TrackerConfig()
    given = {name: value for name, value in overrides.items() if value is not None}
    try:
        config = replace(config, cls=cls)
    except ValueError as exc:
        raise DataError(str(exc)) from None
    try:
        return replace(config, **given)
    except ValueError as exc:
        options = " ".join(f"--{name} {value}" for name, value in given.items())
        raise DataError(f"{options}: {exc}") from None


def check_model_domain(choice: ModelChoice, cls: str, sequences: list[Any]) -> DomainCheck:
    """:func:`tracker.domain.check_domain` of the chosen model on the run's detections of
    ``cls``, pooled over ``sequences`` (:class:`~tracker.sequence.Sequence`)."""
    detector = detector_of(sequences[0], cls) if sequences else None
    tables = ((s.detections.of_class(cls), SequenceSensors.from_sequence(s)) for s in sequences)
    return check_domain(choice.name, choice.training, detector,
                        *detection_sample(choice.model, tables))


def detector_of(seq: Any, cls: str) -> str | None:
    """The detector of a sequence's detections (:func:`~tracker.domain.detector_name` of its
    detection file's folder), None without one."""
    return detector_name(seq.detections_path.parent, cls) \
        if seq.detections_path is not None else None


def tracker_settings(cls: str, model: str | Path | None, overrides: dict[str, Any],
                     first: Any = None) -> tuple[CostModel, TrackerConfig, Path | None]:
    """The cost model, the effective :class:`~tracker.config.TrackerConfig` and the model path
    that ``python -m tracker.track`` uses (``workbench.batch`` uses the same, so their result
    files are the same to the byte).

    ``cls``: the KITTI class name; ``model``: a model file (None: :func:`choose_model`'s choice
    for the detections); ``overrides``: as :func:`effective_config`; ``first``: the run's
    :class:`~tracker.sequence.Sequence` (or a list of them, the first judged for the learned
    model's inputs): then :meth:`ModelChoice.line` and, when the detections do not fit the
    model (:func:`check_model_domain` over all of them), its one warning line go to stderr.
    Without ``first`` nothing is printed (a task that runs the plan's model by path).
    """
    sequences = [] if first is None else list(first) if isinstance(first, (list, tuple)) \
        else [first]
    detections = sensors = detector = None
    if sequences:
        detections = sequences[0].detections.of_class(cls)
        sensors = SequenceSensors.from_sequence(sequences[0])
        detector = detector_of(sequences[0], cls)
    choice = choose_model(cls, model, detections, sensors, detector)
    config = effective_config(choice, cls, overrides)
    if sequences:
        print(choice.line(), file=sys.stderr)
        warning = check_model_domain(choice, cls, sequences).warning()
        if warning:
            print(warning, file=sys.stderr)
    return choice.model, config, choice.path
