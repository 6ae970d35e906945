"""The learned cost model: theta from the paper's networks (:mod:`tracker.nets`).

:class:`LearnedCostModel` holds a network's architecture (:class:`~tracker.nets.NetConfig`)
and weights. For a window it computes the network inputs once per detection
(:mod:`tracker.nets.inputs`), runs the nets and returns :class:`~tracker.costs.Costs` whose
``link_parts`` hold each branch's additive contribution to theta_link (geometry, BEV, frontal
view, appearance, bias). The inputs present decide which branches run: with boxes only
(``../shared/kitti``) the geometry and BEV branches run, the frontal view needs the
calibration's P2 (:class:`SequenceSensors`), the appearance branches need images and a model
trained with them.

Two backends, one model: the branches decide. A model whose branches are all torch-free
(geometry, BEV, frontal view; the shipped Car model) runs in numpy
(:class:`~tracker.nets.NumpyTrackingNet`), so tracking with it never imports torch: importing
torch takes 1.2-2.4 s on a CPU machine (ten times the tracking of a short sequence) and is the
``learn`` extra, which deployment should not need. A model with the appearance branches
(convolutions) runs the torch modules (:class:`~tracker.nets.TrackingNet`, torch imported
then). Training always uses the torch modules; both backends give the same theta to float32
rounding (``tests/tracker/test_learn_numpy.py``). This module imports torch only for the
torch backend.

Model file (written by :func:`save_learned_model`): a numpy ``.npz`` archive (uncompressed zip
of ``.npy`` arrays) holding the state dict, one float32 array per name
(``detection.geometry.hidden.weight`` ...), plus ``__model__``, a 0-d unicode array with the
JSON header::

    {"format": "mot-workbench/learned-cost-model", "version": 2,
     "net_config": NetConfig.to_dict(), "tracker": TrackerConfig.to_dict() or None,
     "training_data": TrainingData.to_dict() or None, "notes": {...how it was made...}}

(``training_data``: what the model was trained on, :mod:`tracker.domain`).

It is read with ``np.load(allow_pickle=False)``: loading never unpickles anything and needs no
torch. The zip entries carry a fixed date, so the same weights give the same bytes.

Reading is strict (:func:`read_learned_file`), and a file that breaks a rule is a
:class:`DataError` naming it, before anything large is allocated:

- the archive's members are ``.npy`` arrays, at most :data:`MAX_MEMBERS`; the shape and dtype
  each declares in its ``.npy`` header (read from the zip members, a few hundred bytes each,
  without decompressing the data) must add up to at most :data:`MAX_WEIGHT_BYTES` (the paper's
  VGG16 model is 122 MB) and the JSON header to at most :data:`MAX_HEADER_BYTES`, so a small
  archive that declares a gigabyte array (a zip bomb) is refused unread;
- the header is JSON nested at most :data:`tracker.textfile.MAX_JSON_DEPTH` deep, with the
  format marker and version; its ``net_config`` within the ranges of
  :class:`~tracker.nets.NetConfig`;
- every weight is a finite float (a NaN weight makes every cost NaN).

Pickles are never loaded: a torch ``.pt`` archive (the format of versions before the ``.npz``,
read by nothing now) or any other pickle is "not a model file".
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import zipfile
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tracker.boxes import BoxesCam
from tracker.costs.base import CostContext, CostModel, Costs, SequenceSensors
from tracker.errors import DataError
from tracker.features import link_features
from tracker.graph import DetectionGraph
from tracker.nets.config import NetConfig
from tracker.nets.inputs import DetectionInputs, LinkInputs, detection_inputs, link_inputs
from tracker.nets.numpy_net import NumpyTrackingNet, ThetaArrays
from tracker.textfile import parse_json

FILE_FORMAT = "mot-workbench/learned-cost-model"
FILE_VERSION = 2                      # the .npz archive (version 1 was a torch pickle)
HEADER = "__model__"                  # the npz member holding the JSON header
ZIP_MAGIC = b"PK\x03\x04"             # an .npz is a zip archive
#: Limits of a model file (module docstring): members of the archive, bytes its arrays declare
#: (4 times the paper's VGG16 model), bytes of the JSON header array (4 bytes per character).
MAX_MEMBERS = 1000
MAX_WEIGHT_BYTES = 512 * 2**20
MAX_HEADER_BYTES = 4 * 2**20
ZIP_DATE = (1980, 1, 1, 0, 0, 0)      # fixed entry dates: reproducible bytes
BACKENDS = ("numpy", "torch")
NO_CONTEXT = CostContext()


class LearnedCostModel(CostModel):
    """Costs from the paper's networks (module docstring).

    ``config`` / ``state``: the architecture and its state dict as arrays (the names of
    ``TrackingNet(config).state_dict()``; the model keeps its own float32 copy). ``notes`` say
    how it was made, ``source`` the file it came from. ``backend``: None chooses ``"numpy"``
    when every branch is torch-free, else ``"torch"``; ``"torch"`` can be forced (comparisons,
    benchmarks), ``"numpy"`` only for torch-free branches (ValueError otherwise). ValueError,
    too, when ``state`` does not fit ``config``.

    The model keeps the inputs of the detections it saw last (:class:`InputCache`: the most
    recent always, older ones up to :data:`INPUT_CACHE_BYTES`), so the tracker's two passes over
    a window (same detections, new links) and the domain check before them
    (:func:`tracker.domain.detection_sample`, every sequence of a run) compute them once.
    """

    def __init__(self, config: NetConfig, state: Mapping[str, np.ndarray],
                 notes: dict[str, Any] | None = None, source: str | None = None,
                 backend: str | None = None):
        if backend is None:
            backend = "numpy" if config.torch_free else "torch"
        if backend not in BACKENDS:
            raise ValueError(f"unknown backend {backend!r} (known: {', '.join(BACKENDS)})")
        self.config = config
        self.backend = backend
        self.notes = dict(notes or {})
        self.source = source
        self._numpy = NumpyTrackingNet(config, state) if backend == "numpy" else None
        self._torch = _torch_net(config, state) if backend == "torch" else None
        self._inputs = InputCache()

    @classmethod
    def from_net(cls, net: Any, notes: dict[str, Any] | None = None, source: str | None = None,
                 backend: str | None = None) -> LearnedCostModel:
        """The model of a :class:`~tracker.nets.TrackingNet` as it is now (a copy of its
        weights: training the net further does not change the model)."""
        return cls(net.config, torch_state_as_arrays(net.state_dict()), notes, source, backend)

    # ------------------------------------------------------------------------ inputs
    def missing_inputs(self, detections: BoxesCam, sensors: SequenceSensors | None) -> list[str]:
        """What this model needs and the data lack (empty: it can run as trained).

        The detection features need real 2D image boxes; a model with a frontal-view branch
        needs the projection matrix P2.
        """
        missing = []
        if len(detections) and not (detections.box2d_px[:, 2:] > 0).any():
            missing.append("2D image boxes in the detections")
        if "frontal" in self.config.branches and (sensors is None or sensors.P2 is None):
            missing.append("calibration (P2) for the frontal view")
        return missing

    def remember_inputs(self, detections: BoxesCam, sensors: SequenceSensors | None,
                        inputs: DetectionInputs) -> None:
        """Use ``inputs`` (already computed, e.g. by training) whenever the tracker asks for
        these very detections with these sensors."""
        self._inputs.put(_digest(detections, sensors is not None and sensors.image is not None),
                         inputs)

    def inputs(self, graph: DetectionGraph, context: CostContext = NO_CONTEXT
               ) -> tuple[DetectionInputs, LinkInputs]:
        """The network inputs of ``graph`` (numpy; :mod:`tracker.nets.inputs`)."""
        sensors = context.sensors
        crop_px = self.config.crop_px if "appearance" in self.config.branches else None
        branches = set(self.config.branches)
        key = _digest(graph.detections, sensors is not None and sensors.image is not None)
        dets = self._inputs.get(key)
        if dets is None:
            dets = detection_inputs(graph.detections, sensors, crop_px, "bev" in branches,
                                    "frontal" in branches, self.config.det_context)
            self._inputs.put(key, dets)
        features = context.link_features
        if features is None:
            features = link_features(graph, context.velocity_mpf)
        poses = sensors.T_world_from_cam if sensors is not None else None
        return dets, link_inputs(graph, features, poses, "bev" in branches)

    # ------------------------------------------------------------------------- theta
    def theta_of_inputs(self, dets: DetectionInputs, links: LinkInputs) -> ThetaArrays:
        """theta (float32 arrays) of given network inputs, on this model's backend."""
        if self._numpy is not None:
            return self._numpy(dets, links)
        import torch

        from tracker.nets.networks import TorchDetections, TorchLinks

        with torch.inference_mode():
            t = self._torch(TorchDetections.of(dets), TorchLinks.of(links))
        return ThetaArrays(_array(t.det), _array(t.link), float(t.new.detach()),
                           float(t.end.detach()), {k: _array(v) for k, v in t.det_parts.items()},
                           {k: _array(v) for k, v in t.link_parts.items()})

    def link_theta(self, dets: DetectionInputs, links: LinkInputs) -> np.ndarray:
        """(L,) float32 theta_link of the match net alone on given inputs (pairs scored by
        :mod:`tracker.learn.matching`; no detection net)."""
        if self._numpy is not None:
            return self._numpy.match(dets, links)[0]
        import torch

        from tracker.nets.networks import TorchDetections, TorchLinks

        with torch.inference_mode():
            theta, _ = self._torch.match(TorchDetections.of(dets), TorchLinks.of(links))
        return _array(theta)

    def theta(self, graph: DetectionGraph, context: CostContext = NO_CONTEXT) -> ThetaArrays:
        return self.theta_of_inputs(*self.inputs(graph, context))

    def costs(self, graph: DetectionGraph, context: CostContext = NO_CONTEXT) -> Costs:
        theta = self.theta(graph, context)
        return Costs(theta_det=theta.det.astype(np.float64),
                     theta_link=theta.link.astype(np.float64),
                     theta_new=theta.new, theta_end=theta.end,
                     link_parts={k: v.astype(np.float64) for k, v in theta.link_parts.items()})

    # ------------------------------------------------------------------- description
    @property
    def theta_new(self) -> float:
        return self._numpy.theta_new if self._numpy is not None else \
            float(self._torch.theta_new.detach())

    @property
    def theta_end(self) -> float:
        return self._numpy.theta_end if self._numpy is not None else \
            float(self._torch.theta_end.detach())

    def to_dict(self) -> dict[str, Any]:
        """What a run's config.json records about this model (not the weights)."""
        return {"kind": "learned", "backend": self.backend, "net_config": self.config.to_dict(),
                "source": self.source, "theta_new": self.theta_new, "theta_end": self.theta_end,
                "notes": self.notes}


def _array(tensor: Any) -> np.ndarray:
    return np.array(tensor.detach().cpu().numpy(), np.float32)


def _torch_net(config: NetConfig, state: Mapping[str, np.ndarray]) -> Any:
    """A TrackingNet in eval mode holding ``state`` (imports torch); ValueError on a misfit."""
    import torch

    from tracker.nets.networks import TrackingNet

    net = TrackingNet(config)
    try:
        net.load_state_dict({k: torch.from_numpy(np.array(v, np.float32))
                             for k, v in state.items()}, strict=True)
    except RuntimeError as exc:
        raise ValueError(str(exc)) from None
    return net.eval()


def torch_state_as_arrays(state: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """A torch state dict as float32 numpy copies, in its order."""
    return {k: np.array(v.detach().cpu().numpy(), np.float32) for k, v in state.items()}


#: Bytes of detection inputs a model keeps beyond the most recent (:class:`InputCache`): the
#: geometry model's inputs of the whole KITTI train split take 3.6 MB; a model with crops or
#: grids keeps about one sequence's.
INPUT_CACHE_BYTES = 64 << 20


class InputCache:
    """Detection inputs by the digest of their detections, least recently used first out: the
    most recent entry always stays, older ones while all of them fit :data:`INPUT_CACHE_BYTES`."""

    def __init__(self) -> None:
        self._entries: OrderedDict[bytes, tuple[DetectionInputs, int]] = OrderedDict()
        self._bytes = 0

    def get(self, key: bytes) -> DetectionInputs | None:
        entry = self._entries.get(key)
        if entry is None:
            return None
        self._entries.move_to_end(key)
        return entry[0]

    def put(self, key: bytes, inputs: DetectionInputs) -> None:
        if key in self._entries:
            self._bytes -= self._entries.pop(key)[1]
        size = _nbytes(inputs)
        self._entries[key] = (inputs, size)
        self._bytes += size
        while len(self._entries) > 1 and self._bytes > INPUT_CACHE_BYTES:
            self._bytes -= self._entries.popitem(last=False)[1][1]

    def __len__(self) -> int:
        return len(self._entries)


def _nbytes(inputs: DetectionInputs) -> int:
    grids = [g for g in (inputs.bev, inputs.frontal) if g is not None]
    return (inputs.features.nbytes + (inputs.crops.nbytes if inputs.crops is not None else 0)
            + sum(g.values.nbytes + g.offsets.nbytes for g in grids))


def _digest(boxes: BoxesCam, with_images: bool) -> bytes:
    h = hashlib.blake2b(digest_size=16)
    for array in (boxes.frame, boxes.xyz_cam_m, boxes.hwl_m, boxes.rotation_y_rad, boxes.score,
                  boxes.box2d_px):
        h.update(np.ascontiguousarray(array).tobytes())
    h.update(bytes([with_images]))
    return h.digest()


# ---------------------------------------------------------------------------- files
@dataclass(frozen=True, eq=False)
class LearnedFile:
    """The checked contents of a model file (module docstring).

    state: {name: float32 array} in the file's order; tracker: TrackerConfig dict or None;
    training_data: TrainingData dict or None.
    """

    net_config: NetConfig
    state: dict[str, np.ndarray]
    tracker: dict[str, Any] | None
    notes: dict[str, Any]
    training_data: dict[str, Any] | None = None


def write_learned_file(path: str | Path, config: NetConfig, state: Mapping[str, np.ndarray],
                       tracker: dict[str, Any] | None, notes: dict[str, Any] | None = None,
                       training_data: dict[str, Any] | None = None) -> None:
    """Write a model file (.npz, module docstring): folders created; whole or absent (a
    temporary sibling renamed into place)."""
    from tracker.outputs import temporary_path

    header = {"format": FILE_FORMAT, "version": FILE_VERSION, "net_config": config.to_dict(),
              "tracker": tracker, "training_data": training_data, "notes": notes or {}}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_path(path)
    try:
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_STORED) as archive:
            _write_member(archive, HEADER, np.array(json.dumps(header, indent=1)))
            for name, array in state.items():
                # (np.ascontiguousarray would turn the 0-d scalars into shape (1,))
                _write_member(archive, name, np.array(array, np.float32, order="C"))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _write_member(archive: zipfile.ZipFile, name: str, array: np.ndarray) -> None:
    # What np.savez writes, with a fixed entry date instead of the current time.
    info = zipfile.ZipInfo(f"{name}.npy", date_time=ZIP_DATE)
    with archive.open(info, "w", force_zip64=True) as f:
        np.lib.format.write_array(f, array, allow_pickle=False)


def save_learned_model(path: str | Path, net: Any, tracker: dict[str, Any] | None,
                       notes: dict[str, Any] | None = None,
                       training_data: dict[str, Any] | None = None) -> None:
    """Write the model file of a :class:`~tracker.nets.TrackingNet` (.npz; module docstring)."""
    write_learned_file(path, net.config, torch_state_as_arrays(net.state_dict()), tracker,
                       notes, training_data)


def read_learned_file(path: str | Path) -> LearnedFile:
    """The checked contents of a model file (the rules of the module docstring); DataError
    naming the file."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: model file not found")
    with open(path, "rb") as f:
        if f.read(4) != ZIP_MAGIC:
            raise DataError(f"{path}: not a learned cost model file (not a zip archive)")
    try:
        with zipfile.ZipFile(path) as archive:
            _check_members(path, archive)
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        raise DataError(f"{path}: not a learned cost model file (a damaged zip archive: "
                        f"{exc})") from None
    try:
        with np.load(path, allow_pickle=False) as archive:
            try:
                text = str(archive[HEADER][()])
            except ValueError as exc:                  # a pickled header
                raise DataError(f"{path}: not a learned cost model file (unreadable "
                                f"{HEADER!r} header: {exc})") from None
            header = parse_json(text, path, f"JSON in the {HEADER!r} header")
            _check_header(path, header, FILE_VERSION)
            state = {}
            for name in archive.files:
                if name == HEADER:
                    continue
                try:
                    array = archive[name]
                except ValueError as exc:              # object arrays need pickle: refused
                    raise DataError(f"{path}: array {name!r} refused by np.load with "
                                    f"allow_pickle=False ({exc})") from None
                if not np.issubdtype(array.dtype, np.floating):
                    raise DataError(f"{path}: array {name!r} has dtype {array.dtype}, "
                                    f"expected float32 weights")
                if not np.isfinite(array).all():
                    raise DataError(f"{path}: array {name!r} holds NaN or infinite weights")
                state[name] = array.astype(np.float32, copy=False)
    except (OSError, zipfile.BadZipFile, EOFError) as exc:
        raise DataError(f"{path}: not a readable learned cost model file ({exc})") from None
    return LearnedFile(_net_config(path, header), state, header.get("tracker"),
                       dict(header.get("notes") or {}), header.get("training_data"))


def read_learned_header(path: str | Path) -> dict[str, Any]:
    """The checked JSON header of a model file alone (the archive's rules of the module
    docstring, without reading the weights); DataError naming the file."""
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as archive:
            _check_members(path, archive)
            with archive.open(f"{HEADER}.npy") as member:
                text = str(np.lib.format.read_array(member, allow_pickle=False)[()])
    except DataError:
        raise
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as exc:
        raise DataError(f"{path}: not a readable learned cost model file ({exc})") from None
    header = parse_json(text, path, f"JSON in the {HEADER!r} header")
    _check_header(path, header, FILE_VERSION)
    return header


def _check_members(path: Path, archive: zipfile.ZipFile) -> None:
    """The rules on the archive's members (module docstring), from the zip directory and each
    member's ``.npy`` header: nothing but those headers is decompressed."""
    names = archive.namelist()
    if any(n.endswith(".pkl") or n.endswith("/data.pkl") for n in names):
        raise DataError(f"{path}: not a model file: a torch / pickle archive, which is never "
                        f"loaded (model files are .npz archives or JSON)")
    if f"{HEADER}.npy" not in names:
        raise DataError(f"{path}: not a learned cost model file (a zip archive without a "
                        f"{HEADER!r} header)")
    if len(names) > MAX_MEMBERS:
        raise DataError(f"{path}: {len(names)} arrays in the archive (at most {MAX_MEMBERS})")
    weight_bytes = 0
    for info in archive.infolist():
        name = info.filename
        if not name.endswith(".npy"):
            raise DataError(f"{path}: member {name!r} is not a .npy array")
        with archive.open(info) as member:
            try:
                version = np.lib.format.read_magic(member)
                read_header = {(1, 0): np.lib.format.read_array_header_1_0,
                               (2, 0): np.lib.format.read_array_header_2_0}.get(version)
                if read_header is None:
                    raise ValueError(f".npy format version {version[0]}.{version[1]}")
                shape, _, dtype = read_header(member)
            except ValueError as exc:
                raise DataError(f"{path}: array {name[:-4]!r}: unreadable .npy header ({exc})"
                                ) from None
        size = math.prod(shape) * dtype.itemsize
        if name == f"{HEADER}.npy":
            if size > MAX_HEADER_BYTES:
                raise DataError(f"{path}: the {HEADER!r} header declares {size:,} bytes (at "
                                f"most {MAX_HEADER_BYTES:,})")
            continue
        weight_bytes += size
        if weight_bytes > MAX_WEIGHT_BYTES:
            raise DataError(f"{path}: array {name[:-4]!r} declares shape {tuple(shape)} "
                            f"{dtype}: the arrays would take more than "
                            f"{MAX_WEIGHT_BYTES // 2**20} MB (a model file's limit)")


def _check_header(path: Path, header: Any, version: int) -> None:
    if not isinstance(header, dict) or header.get("format") != FILE_FORMAT:
        raise DataError(f"{path}: not a learned cost model file (no format "
                        f"{FILE_FORMAT!r} marker)")
    if header.get("version") != version:
        raise DataError(f"{path}: learned model file version {header.get('version')!r}, this "
                        f"code reads version {version} in this container")
    if not isinstance(header.get("net_config"), dict):
        raise DataError(f"{path}: learned model file without a 'net_config' table")
    for key in ("tracker", "notes", "training_data"):
        if header.get(key) is not None and not isinstance(header[key], dict):
            raise DataError(f"{path}: the header's {key!r} must be an object ({{...}}) or "
                            f"null, got {type(header[key]).__name__}")


def _net_config(path: Path, header: dict[str, Any]) -> NetConfig:
    try:
        return NetConfig.from_dict(header["net_config"])
    except (TypeError, ValueError) as exc:
        raise DataError(f"{path}: invalid net_config ({exc})") from None


def load_learned_model(path: str | Path, backend: str | None = None
                       ) -> tuple[LearnedCostModel, dict[str, Any] | None]:
    """(model, tracker settings dict or None) of a model file (``backend``: as
    :class:`LearnedCostModel`); DataError naming the file."""
    data = read_learned_file(path)
    try:
        model = LearnedCostModel(data.net_config, data.state, data.notes, source=str(path),
                                 backend=backend)
    except ValueError as exc:
        raise DataError(f"{path}: learned model weights do not fit its net_config ({exc})"
                        ) from None
    except ImportError as exc:
        raise DataError(f"{path}: the branches {list(data.net_config.branches)} need torch "
                        f"({exc})") from None
    return model, data.tracker
