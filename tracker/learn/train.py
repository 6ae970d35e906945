"""Training the networks: end-to-end through the LP (the paper's Algorithm 2) or piecewise.

- ``end2end``: every step takes a batch of training windows (:mod:`tracker.learn.data`), runs
  the nets, solves loss-augmented inference per window and back-propagates the structured hinge
  (:mod:`tracker.learn.hinge`): the subgradient y* - y_hat flows into theta_det, theta_link,
  theta_new and theta_end and on through both networks. The step's loss is the summed hinge
  over the batch divided by its number of detections (so its scale does not depend on how
  crowded the windows are); the task loss is Delta(y*, y_hat) per detection.
- ``piecewise`` (the paper's baseline): the detection net is trained with binary cross-entropy
  on "true detection" (y_hat_det) and the match net on y_hat_link (the link joins consecutive
  detections of one object), each on its own; afterwards theta_new = theta_end = -c and a scale
  s of theta_link are fitted
  (c from :data:`NEW_END_GRID`, s from :data:`LINK_SCALE_GRID`) by the devkit MOTA of tracking
  the training sequences. (The scale is needed: summed over a chain, the link log-odds of a
  consistent run of false detections outweigh their detection log-odds; the spatial model's
  fit tunes the same scale.)

Optimiser: Adam (``torch.optim.AdamW``: Adam with decoupled weight decay), betas (0.9, 0.999)
as in the paper, but lr 1e-3 instead of its 1e-5: the paper fine-tunes ImageNet VGG16 on a GPU
for many iterations, here small nets start from the paper's 1e-3-std initialisation and must
train in minutes on a CPU. Measured in 5-fold CV on the KITTI train split (README): 3e-4
needs about twice the epochs for the same MOTA, 1e-5 and 1e-2 are in the README's table. The
weight decay is the max-margin regulariser (without one, scaling theta up lowers the hinge
without tracking any better); 1e-4 and 1e-2 gave the same CV MOTA.

With ``pretrain_epochs`` the end2end run starts with that many piecewise (BCE) epochs, and with
``aux_bce`` the BCE losses are added to the hinge; both default to 0 (the paper's end2end).

Reproducibility: one ``torch.Generator`` (initialisation) and one ``numpy.random.Generator``
(window order), both from ``seed``; no global seeding. :func:`train` returns per-step records
as data (:class:`~tracker.learn.records.StepRecord`), passes each to an optional ``on_step``
callback (the workbench's Rerun logger is one) and writes resumable checkpoints when given a
folder.
"""

from __future__ import annotations

import functools
import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tracker.config import TrackerConfig
from tracker.costs.learned import LearnedCostModel
from tracker.geometry import bev_corners
from tracker.learn.data import VELOCITY_MODES, LabelledSequence, TrainingWindow, make_windows
from tracker.learn.evaluate import sequence_counts, summarise, track_sequences
from tracker.learn.hinge import structured_hinge, task_weights
from tracker.learn.matching import (
    CandidatePairs,
    best_threshold,
    candidate_pairs,
    net_pair_scores,
)
from tracker.learn.output_settings import choose_output_settings
from tracker.learn.records import (
    EpochRecord,
    StepRecord,
    TrainedModel,
    TrainResult,
    ValidationView,
)
from tracker.nets import (
    DetectionInputs,
    LinkInputs,
    NetConfig,
    TorchDetections,
    TorchLinks,
    TrackingNet,
)

MODES = ("end2end", "piecewise")
NEW_END_GRID = (1.0, 2.0, 3.0, 4.0, 6.0)
LINK_SCALE_GRID = (0.5, 1.0)
CHECKPOINT_FORMAT = "mot-workbench/training-checkpoint"


@dataclass(frozen=True)
class TrainConfig:
    """Everything that decides a training run (written beside its checkpoints).

    mode:            ``end2end`` or ``piecewise``.
    epochs:          passes over the training windows.
    window:          frames per training window.
    stride:          frames between window starts (0: ``window // 2``).
    batch_windows:   windows per optimiser step.
    lr, betas, weight_decay: Adam (AdamW) settings (module docstring).
    task_weights:    (detection, link, new/end) weights of the Hamming task loss
                     (:func:`tracker.learn.hinge.task_weights`; (1, 1, 1): the paper's).
    solver:          ``mcf`` or ``lp`` for loss-augmented inference.
    velocity_modes:  link-feature settings of the windows (:mod:`tracker.learn.data`).
    seed:            seeds the torch and numpy generators.
    val_every:       steps between validation matching-error records (0: only at epoch ends).
    net:             architecture; its branches are cut to the inputs the data have.
    tracker:         the tracker settings the model is trained for and shipped with.
    fit_output:      after training, choose the output post-processing on the training
                     sequences' MOTA (:mod:`tracker.learn.output_settings`; else keep
                     ``tracker``'s).
    pretrain_epochs: end2end only: the first epochs train the nets piecewise (BCE), the hinge
                     takes over after them (0: the hinge from the start, as in the paper).
    aux_bce:         end2end only: weight of the piecewise BCE losses added to the hinge
                     (0: the hinge alone).
    """

    mode: str = "end2end"
    epochs: int = 6
    window: int = 10
    stride: int = 0
    batch_windows: int = 4
    lr: float = 1e-3
    betas: tuple[float, float] = (0.9, 0.999)
    weight_decay: float = 1e-4
    task_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)
    solver: str = "mcf"
    velocity_modes: tuple[str, ...] = VELOCITY_MODES
    seed: int = 0
    val_every: int = 50
    net: NetConfig = field(default_factory=NetConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    fit_output: bool = True
    pretrain_epochs: int = 0
    aux_bce: float = 0.0

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"unknown mode {self.mode!r} (one of {', '.join(MODES)})")
        if self.window < 2 or self.epochs < 0 or self.batch_windows < 1:
            raise ValueError("need window >= 2, epochs >= 0 and batch_windows >= 1")

    @property
    def effective_stride(self) -> int:
        return self.stride or max(1, self.window // 2)

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["net"] = self.net.to_dict()
        out["tracker"] = self.tracker.to_dict()
        out["betas"] = list(self.betas)
        out["task_weights"] = list(self.task_weights)
        out["velocity_modes"] = list(self.velocity_modes)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        values = dict(data)
        values["net"] = NetConfig.from_dict(values.get("net", {}))
        values["tracker"] = TrackerConfig.from_dict(values.get("tracker", {}))
        values["betas"] = tuple(values.get("betas", (0.9, 0.999)))
        values["task_weights"] = tuple(values.get("task_weights", (1.0, 1.0, 1.0)))
        values["velocity_modes"] = tuple(values.get("velocity_modes", VELOCITY_MODES))
        return cls(**values)


# ------------------------------------------------------------------------------ batching
def batch_inputs(windows: list[TrainingWindow]) -> tuple[TorchDetections, TorchLinks]:
    dets = DetectionInputs.concatenate([w.detections for w in windows])
    links = LinkInputs.concatenate([w.links for w in windows],
                                   [w.graph.n_det for w in windows])
    return TorchDetections.of(dets), TorchLinks.of(links)


def split_theta(theta, windows: list[TrainingWindow]):
    """Per-window views of a batched Theta (detections and links in window order)."""
    from tracker.nets.networks import Theta

    out, d0, l0 = [], 0, 0
    for w in windows:
        d1, l1 = d0 + w.graph.n_det, l0 + w.graph.n_link
        out.append(Theta(theta.det[d0:d1], theta.link[l0:l1], theta.new, theta.end, {}, {}))
        d0, l0 = d1, l1
    return out


def net_branches(config: NetConfig, sequences: list[LabelledSequence]) -> NetConfig:
    """The architecture cut to the inputs the training data have (no images: no appearance;
    no calibration: no frontal view), so a model never ships untrained branches."""
    has_images = all(s.has_images for s in sequences)
    has_frontal = all(s.inputs.frontal is not None for s in sequences)
    keep = tuple(b for b in config.branches
                 if (b != "appearance" or has_images) and (b != "frontal" or has_frontal))
    return replace(config, branches=keep)


def new_net(config: TrainConfig, sequences: list[LabelledSequence],
            windows: list[TrainingWindow]) -> TrackingNet:
    generator = torch.Generator().manual_seed(config.seed)
    net = TrackingNet(net_branches(config.net, sequences), generator)
    net.fit_normalisation(np.concatenate([s.inputs.features for s in sequences]),
                          np.concatenate([w.links.features for w in windows]))
    return net


# ---------------------------------------------------------------------------- validation
@dataclass(frozen=True, eq=False)
class Validation:
    """Validation data: sequences (tracking MOTA per epoch), their candidate pairs and the
    training sequences' (matching error, :mod:`tracker.learn.matching`: the threshold is the
    best one on the training pairs, as in the matching table, but the net scored without
    velocities, the first pass's inputs: a first pass over every training sequence at every
    validation would cost more than the training), and one fixed window for
    :class:`ValidationView`."""

    sequences: list[LabelledSequence]
    pairs: list[CandidatePairs]
    train_pairs: list[CandidatePairs]
    view_window: TrainingWindow | None

    @classmethod
    def of(cls, sequences: list[LabelledSequence], train_sequences: list[LabelledSequence],
           config: TrainConfig) -> Validation | None:
        if not sequences:
            return None
        windows = make_windows(sequences, config.window, config.window, config.tracker,
                               ("none",))
        # The fixed window to draw: the one with the most labelled links (most to get wrong).
        view = max(windows, key=lambda w: int((w.link_label >= 0).sum()), default=None)
        gate = config.tracker.graph
        return cls(sequences, [candidate_pairs(s, gate) for s in sequences],
                   [candidate_pairs(s, gate) for s in train_sequences], view)


def matching_error(net: TrackingNet, pairs: list[CandidatePairs],
                   threshold_pairs: list[CandidatePairs]) -> float:
    """Match-net error on ``pairs`` at the threshold that is best on ``threshold_pairs``."""
    scores = np.concatenate([net_pair_scores(net, p) for p in threshold_pairs])
    threshold = best_threshold(scores, np.concatenate([p.positive for p in threshold_pairs]))
    wrong = total = 0
    for p in pairs:
        same = net_pair_scores(net, p) > threshold
        wrong += int((same != p.positive).sum())
        total += len(p)
    return wrong / total if total else float("nan")


def validation_view(net: TrackingNet, window: TrainingWindow, config: TrainConfig
                    ) -> ValidationView:
    with torch.inference_mode():
        dets, links = batch_inputs([window])
        result = structured_hinge(net(dets, links), window.graph, window.y_hat, config.solver,
                                  task_weights(window.graph, *config.task_weights))
    g = window.graph
    y_star, y_hat = result.y_star, window.y_hat
    diff = np.flatnonzero(y_star[g.link_slice] != y_hat[g.link_slice])
    return ValidationView(
        sequence=window.sequence, frames=window.frames,
        corners_xz_m=bev_corners(g.boxes_ref), true_det=window.det_label > 0,
        chosen_det=y_star[g.det_slice] > 0, link_src=g.link_src[diff], link_dst=g.link_dst[diff],
        wrongly_chosen=y_star[g.link_slice][diff] > 0)


# ------------------------------------------------------------------------------ training
def train(sequences: list[LabelledSequence], config: TrainConfig,
          validation: list[LabelledSequence] | None = None,
          on_step: Callable[[StepRecord], None] | None = None,
          on_epoch: Callable[[EpochRecord, Callable[[], TrainedModel]], None] | None = None,
          checkpoint_dir: str | Path | None = None, resume: bool = False,
          progress: Callable[[int, int, float], None] | None = None,
          select_best: bool = True) -> TrainResult:
    """Train on ``sequences`` (module docstring).

    validation: sequences scored after every epoch (devkit MOTA) and used for the per-step
        validation records; with ``select_best`` the best epoch's weights are the result's net
        (model selection on these sequences: never pass the sequences you report on).
    on_step / on_epoch: callbacks receiving each record (and, for on_epoch, a function that
        returns the trackable model at that epoch, a :class:`TrainedModel` from
        :func:`complete_model`: built on the first call only, since it tracks every training
        sequence).
    checkpoint_dir: ``checkpoint.pt`` is written there after every epoch; ``resume`` continues
        from it (same config required).
    progress(n_steps_done, n_steps_total, loss): called after every step (a progress bar).
    """
    windows = make_windows(sequences, config.window, config.effective_stride, config.tracker,
                           config.velocity_modes)
    if not windows:
        raise ValueError("no training window has two or more detections")
    net = new_net(config, sequences, windows)
    val = Validation.of(validation or [], sequences, config)
    optimiser = torch.optim.AdamW(net.parameters(), lr=config.lr, betas=config.betas,
                                  weight_decay=config.weight_decay)
    order_rng = np.random.default_rng(config.seed)
    steps: list[StepRecord] = []
    epochs: list[EpochRecord] = []
    epoch_model: Callable[[], TrainedModel] | None = None
    start_epoch, step = 0, 0
    total_steps = config.epochs * -(-len(windows) // config.batch_windows)
    best: tuple[float, int, dict, dict] | None = None
    checkpoint = Path(checkpoint_dir) / "checkpoint.pt" if checkpoint_dir else None
    if resume and checkpoint is not None and checkpoint.is_file():
        state = load_checkpoint(checkpoint, config)
        net.load_state_dict(state["net"])
        optimiser.load_state_dict(state["optimiser"])
        order_rng.bit_generator.state = json.loads(state["rng"])
        start_epoch, step = int(state["epoch"]), int(state["step"])
        steps = [StepRecord(**r) for r in json.loads(state["steps"])]
        epochs = [EpochRecord(**r) for r in json.loads(state["epochs"])]
        if state.get("best_net") is not None:
            best = (float(state["best_score"]), int(state["best_epoch"]), state["best_net"],
                    json.loads(state["best_tracker"]))

    for epoch in range(start_epoch, config.epochs):
        started = time.perf_counter()
        net.train()
        order = order_rng.permutation(len(windows))
        losses = []
        for b in range(0, len(order), config.batch_windows):
            batch = [windows[i] for i in order[b:b + config.batch_windows]]
            loss, task = _step(net, optimiser, batch, config, epoch)
            losses.append(loss)
            step += 1
            val_error = view = None
            if val is not None and config.val_every and step % config.val_every == 0:
                val_error, view = _validate(net, val, config)
            record = StepRecord(step, epoch, loss, task, float(net.theta_new.detach()),
                                float(net.theta_end.detach()), val_error, view)
            steps.append(record)
            if on_step is not None:
                on_step(record)
            if progress is not None:
                progress(step, total_steps, loss)
        net.eval()
        val_summary = None
        epoch_model = functools.cache(lambda: complete_model(net, sequences, config))
        if val is not None:
            complete = epoch_model()
            tracks = track_sequences(LearnedCostModel.from_net(complete.net), val.sequences,
                                     complete.tracker)
            counts = sequence_counts(val.sequences, tracks, config.tracker.cls)
            val_summary = summarise(counts.values())
            val_error, view = _validate(net, val, config)
            val_summary["matching_error"] = val_error
            record = StepRecord(step, epoch, float(np.mean(losses)), None,
                                float(net.theta_new.detach()), float(net.theta_end.detach()),
                                val_error, view)
            steps.append(record)
            if on_step is not None:
                on_step(record)
            if select_best and (best is None or val_summary["mota"] > best[0]):
                best = (val_summary["mota"], epoch, _state_copy(complete.net),
                        complete.tracker.to_dict())
        epoch_record = EpochRecord(epoch, float(np.mean(losses)), val_summary,
                                   time.perf_counter() - started)
        epochs.append(epoch_record)
        if on_epoch is not None:
            on_epoch(epoch_record, epoch_model)
        if checkpoint is not None:
            save_checkpoint(checkpoint, net, optimiser, order_rng, epoch + 1, step, steps, epochs,
                            config, best)
    best_epoch = None
    if best is not None:
        net.load_state_dict(best[2])
        best_epoch = best[1]
        tracker = TrackerConfig.from_dict(best[3])
    else:   # the last epoch's model when one was built (the net has not changed since)
        final = epoch_model() if epoch_model is not None else complete_model(net, sequences,
                                                                              config)
        net, tracker = final.net, final.tracker
    net.eval()
    return TrainResult(net, tracker, steps, epochs, best_epoch)


def complete_model(net: TrackingNet, sequences: list[LabelledSequence], config: TrainConfig
                   ) -> TrainedModel:
    """The trackable model at this point of training: the net itself (end2end), or a copy with
    new / end and the link scale fitted on ``sequences`` (piecewise, :func:`fit_new_end`); and
    the tracker settings, output post-processing chosen on ``sequences`` when
    ``config.fit_output`` (:func:`tracker.learn.output_settings.choose_output_settings`)."""
    if config.mode == "piecewise":
        import copy

        net = copy.deepcopy(net).eval()
        fit_new_end(net, sequences, config.tracker)
    tracker = (choose_output_settings(LearnedCostModel.from_net(net), sequences, config.tracker)
               if config.fit_output else config.tracker)
    return TrainedModel(net, tracker)


def _step(net: TrackingNet, optimiser: torch.optim.Optimizer, batch: list[TrainingWindow],
          config: TrainConfig, epoch: int = 0) -> tuple[float, float | None]:
    dets, links = batch_inputs(batch)
    theta = net(dets, links)
    n_det = max(sum(w.graph.n_det for w in batch), 1)
    optimiser.zero_grad()
    task_total = None
    hinge = config.mode == "end2end" and epoch >= config.pretrain_epochs
    if hinge:
        total = theta.det.new_zeros(())
        task_total = 0.0
        for w, t in zip(batch, split_theta(theta, batch), strict=True):
            result = structured_hinge(t, w.graph, w.y_hat, config.solver,
                                      task_weights(w.graph, *config.task_weights))
            total = total + result.loss
            task_total += result.task_loss
        loss = total / n_det
        task_total /= n_det
        if config.aux_bce:
            loss = loss + config.aux_bce * _piecewise_loss(theta, batch)
    else:
        loss = _piecewise_loss(theta, batch)
    loss.backward()
    optimiser.step()
    return float(loss.detach()), task_total


def _piecewise_loss(theta, batch: list[TrainingWindow]) -> torch.Tensor:
    """BCE of theta_det on y_hat_det ("true detection") plus BCE of theta_link on y_hat_link
    (the link is in the ground-truth assignment: both ends the same object, nothing of it in
    between): each variable of y_hat classified on its own, the same targets as end2end."""
    det_label = torch.from_numpy(np.concatenate([w.det_label for w in batch]))
    link_label = torch.from_numpy(np.concatenate(
        [w.y_hat[w.graph.link_slice] for w in batch]).astype(np.float32))
    bce = torch.nn.functional.binary_cross_entropy_with_logits
    loss = bce(theta.det, det_label)
    if len(link_label):
        loss = loss + bce(theta.link, link_label)
    return loss


def _validate(net: TrackingNet, val: Validation, config: TrainConfig
              ) -> tuple[float, ValidationView | None]:
    net.eval()
    error = matching_error(net, val.pairs, val.train_pairs)
    view = validation_view(net, val.view_window, config) if val.view_window else None
    net.train()
    return error, view


def fit_new_end(net: TrackingNet, sequences: list[LabelledSequence], tracker: TrackerConfig
                ) -> tuple[float, float]:
    """Piecewise: theta_new = theta_end = -c and theta_link scaled by s, (c, s) from
    :data:`NEW_END_GRID` x :data:`LINK_SCALE_GRID` maximising the devkit MOTA of tracking the
    (training) ``sequences``; returns (c, s). The net is left with the best pair."""
    best, best_mota = (NEW_END_GRID[0], 1.0), -np.inf
    applied = 1.0
    for s in LINK_SCALE_GRID:
        net.match.scale_(s / applied)
        applied = s
        for c in NEW_END_GRID:
            with torch.no_grad():
                net.theta_new.fill_(-c)
                net.theta_end.fill_(-c)
            tracks = track_sequences(LearnedCostModel.from_net(net), sequences, tracker)
            counts = sequence_counts(sequences, tracks, tracker.cls)
            score = summarise(counts.values())["mota"]
            if score > best_mota:
                best, best_mota = (c, s), score
    net.match.scale_(best[1] / applied)
    with torch.no_grad():
        net.theta_new.fill_(-best[0])
        net.theta_end.fill_(-best[0])
    return best


# --------------------------------------------------------------------------- checkpoints
def _state_copy(net: TrackingNet) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in net.state_dict().items()}


def save_checkpoint(path: Path, net: TrackingNet, optimiser: torch.optim.Optimizer,
                    rng: np.random.Generator, epoch: int, step: int, steps: list[StepRecord],
                    epochs: list[EpochRecord], config: TrainConfig,
                    best: tuple[float, int, dict, dict] | None) -> None:
    """A resumable checkpoint (plain containers and tensors: loads with weights_only)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {"format": CHECKPOINT_FORMAT, "config": json.dumps(config.to_dict(), sort_keys=True),
            "net": _state_copy(net), "optimiser": optimiser.state_dict(),
            "rng": json.dumps(rng.bit_generator.state), "epoch": epoch, "step": step,
            "steps": json.dumps([s.to_json() for s in steps]),
            "epochs": json.dumps([asdict(e) for e in epochs]),
            "best_score": best[0] if best else None, "best_epoch": best[1] if best else None,
            "best_net": best[2] if best else None,
            "best_tracker": json.dumps(best[3]) if best else None}
    tmp = path.with_suffix(".tmp")
    torch.save(data, tmp)
    tmp.replace(path)          # a crash mid-write never leaves a half checkpoint


def load_checkpoint(path: Path, config: TrainConfig) -> dict[str, Any]:
    from tracker.errors import DataError

    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise DataError(f"{path}: unreadable checkpoint ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        raise DataError(f"{path}: not a training checkpoint")
    saved = json.loads(data["config"])
    now = config.to_dict()
    changed = sorted(k for k in now if k != "epochs" and saved.get(k) != json.loads(
        json.dumps(now[k])))
    if changed:
        raise DataError(f"{path}: checkpoint was made with other settings ({', '.join(changed)}"
                        f" differ); --resume needs the same configuration")
    return data
