"""Hand-built tiny runs for the explanation tests.

A few cars drive away from the camera in straight lanes (:class:`TinyWorld`); the detections are
chosen by hand (copies of the label boxes, shifted copies, false ones), each named like ``A3``
(car A's detection at frame 3); a cost model scripts every theta by those names
(:class:`ScriptedCosts`). The real tracker, evaluation, association and analysis then run on it,
so a test can build exactly the situation one cause names and read the explanation back.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from tracker.association import match_to_ground_truth
from tracker.boxes import BoxesCam
from tracker.calib import kitti_reference_calib, write_calib
from tracker.config import TrackerConfig
from tracker.costs import CostModel, Costs
from tracker.geometry import project_boxes_to_image
from tracker.graph import GraphConfig
from tracker.kitti import write_detections, write_seqmap, write_tracking_file
from tracker.metrics import EvalConfig, evaluate
from tracker.sequence import SEQMAP_NAME, Sequence
from tracker.tracking import Tracker
from workbench.analysis.errors import ErrorTable
from workbench.analysis.pipeline import analyse_sequence
from workbench.analysis.run import RunData

HWL_M = (1.5, 1.6, 3.9)
#: Plain tracking: one window, one pass, consecutive links only, no post-processing.
PLAIN = TrackerConfig(cls="Car", solver="lp", window=0, two_pass=False,
                      graph=GraphConfig(max_gap=1))


class ScriptedCosts(CostModel):
    """theta by detection name: ``theta[name]`` for a detection, ``theta[(src, dst)]`` for a
    link; otherwise a true detection +2, a false one -2, a link within one object +3 (a skip
    link +1), any other link -3 (still a candidate: above new + end), new and end -2.5."""

    def __init__(self, gt: BoxesCam, names: list[str], theta: dict):
        self.gt, self.names, self.theta = gt, names, theta

    def costs(self, graph, context) -> Costs:
        gid, _ = match_to_ground_truth(graph.detections, self.gt, "Car")
        name = [self.names[int(round(s)) - 10] for s in graph.detections.score]
        src, dst = graph.link_src, graph.link_dst
        same = (gid[src] >= 0) & (gid[src] == gid[dst])
        gap = graph.detections.frame[dst] - graph.detections.frame[src]
        link = np.where(same, np.where(gap == 1, 3.0, 1.0), -3.0)
        for k in range(graph.n_link):
            link[k] = self.theta.get((name[src[k]], name[dst[k]]), link[k])
        det = np.array([self.theta.get(n, 2.0 if g >= 0 else -2.0)
                        for n, g in zip(name, gid, strict=True)], np.float64)
        return Costs(det.reshape(graph.n_det), link, -2.5, -2.5)


class TinyWorld:
    """Cars in lanes (x metres, driving away along z at ``vz`` m/frame), labelled in every
    frame they exist, with hand-picked detections (module docstring)."""

    def __init__(self, root: Path, num_frames: int = 8):
        self.root, self.num_frames = Path(root), num_frames
        self.cars: dict[str, tuple[int, float, float, float, range]] = {}
        self.classes: dict[str, str] = {}
        self.names: list[str] = []
        self.boxes: list[BoxesCam] = []

    def car(self, name: str, x_m: float, z_m: float, frames: range | None = None,
            vz_mpf: float = 0.5, cls: str = "Car") -> int:
        """Add a car (or an object of another label class); returns its GT id (1, 2, ...)."""
        gid = len(self.cars) + 1
        self.cars[name] = (gid, x_m, z_m, vz_mpf, frames or range(self.num_frames))
        self.classes[name] = cls
        return gid

    def gt_box(self, name: str, frame: int, dx_m: float = 0.0, dz_m: float = 0.0) -> BoxesCam:
        gid, x, z, vz, _ = self.cars[name]
        box = BoxesCam.create(xyz_cam_m=[[x + dx_m, 1.6, z + vz * frame + dz_m]], hwl_m=[HWL_M],
                              rotation_y_rad=[-np.pi / 2], frame=frame, track_id=gid,
                              cls_name=self.classes[name], truncation=0.0, occlusion=0,
                              alpha_rad=0.0)
        box2d, _ = project_boxes_to_image(box, kitti_reference_calib().P2)
        return box.replace(box2d_px=box2d)

    def detect(self, name: str, frames=None, skip=(), label: str | None = None,
               dx_m: float = 0.0, dz_m: float = 0.0) -> list[int]:
        """Detections of car ``name`` (its box shifted by dx, dz), named ``{label}{frame}``;
        returns their names' indices."""
        frames = self.cars[name][4] if frames is None else frames
        out = []
        for f in frames:
            if f in skip:
                continue
            box = self.gt_box(name, f, dx_m, dz_m).replace(cls=np.array(["Car"], "<U16"))
            out.append(self._add(f"{label or name}{f}", box))
        return out

    def false_detections(self, label: str, x_m: float, z_m: float, frames) -> None:
        """Detections of no object, named ``{label}{frame}``."""
        for f in frames:
            box = BoxesCam.create(xyz_cam_m=[[x_m, 1.6, z_m]], hwl_m=[HWL_M],
                                  rotation_y_rad=[-np.pi / 2], frame=f, alpha_rad=0.0)
            box2d, _ = project_boxes_to_image(box, kitti_reference_calib().P2)
            self._add(f"{label}{f}", box.replace(box2d_px=box2d))

    def _add(self, name: str, box: BoxesCam) -> int:
        self.names.append(name)
        self.boxes.append(box.replace(score=np.array([10.0 + len(self.names) - 1])))
        return len(self.names) - 1

    def sequence(self) -> Sequence:
        """Write calib, labels and detections; the sequence ``0000`` over them."""
        training = self.root / "training"
        (training / "calib").mkdir(parents=True, exist_ok=True)
        write_calib(training / "calib" / "0000.txt", kitti_reference_calib())
        write_seqmap(training / SEQMAP_NAME, {"0000": self.num_frames})
        labels = BoxesCam.concatenate([self.gt_box(name, f) for name, car in self.cars.items()
                                       for f in car[4]])
        write_tracking_file(training / "label_02" / "0000.txt", labels, with_score=False)
        detections = BoxesCam.concatenate(self.boxes)
        write_detections(self.root / "dets" / "0000.txt", detections)
        return Sequence(self.root, "0000", self.root / "dets")

    def run(self, theta: dict | None = None, config: TrackerConfig = PLAIN) -> RunData:
        """Track with the scripted costs; the run, evaluated in 2D."""
        seq = self.sequence()
        model = ScriptedCosts(seq.gt, self.names, theta or {})
        tracking = Tracker(model, config).track_sequence(seq)
        evaluation = evaluate({seq.name: seq.gt}, {seq.name: tracking.tracks},
                              {seq.name: seq.num_frames}, EvalConfig())
        gt_ids, _ = match_to_ground_truth(tracking.detections, seq.gt, "Car")
        return RunData(seq, "Car", tracking.tracks, tracking.detections, tracking, config,
                       evaluation, gt_ids, model)

    def det(self, run: RunData, name: str) -> int:
        """The row in ``run.detections`` of the detection called ``name``."""
        rows = np.flatnonzero(np.round(run.detections.score) == 10 + self.names.index(name))
        assert len(rows) == 1, name
        return int(rows[0])


def with_tracks(run: RunData, tracks: BoxesCam, mode: str = "2d") -> RunData:
    """The run with hand-edited track boxes, evaluated again (``mode``: 2d or 3d)."""
    seq = run.sequence
    evaluation = evaluate({seq.name: seq.gt}, {seq.name: tracks}, {seq.name: seq.num_frames},
                          EvalConfig(mode=mode))
    return replace(run, tracks=tracks, evaluation=evaluation)


def explained(run: RunData, margins: bool = True) -> ErrorTable:
    """The run's error table: explanations, and the margins of the scripted model."""
    return analyse_sequence(run, run.evaluation.config, run.model, blame=False,
                            margins=margins, images=False, decision_margins=False).errors


def event(table: ErrorTable, kind: str, frame: int, gt_id: int | None = None,
          track_id: int | None = None) -> ErrorTable:
    """The one event of that kind at that frame (of that object or track)."""
    r = table.records
    rows = (r.kind == kind) & (r.frame == frame)
    if gt_id is not None:
        rows &= r.gt_id == gt_id
    if track_id is not None:
        rows &= r.track_id == track_id
    assert rows.sum() == 1, (kind, frame, gt_id, track_id, table.event_id.tolist())
    return table[rows]
