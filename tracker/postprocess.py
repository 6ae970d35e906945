"""Output post-processing of tracks: drop short or weak tracks, fill gaps, extend starts, smooth.

Applied to a sequence's stitched tracks after the last window (settings chosen on the train
split by the one output-settings search, :mod:`tracker.learn.output_settings`). Every function
takes and returns a frame-sorted :class:`BoxesCam` with ``track_id`` set. Only smoothing
changes kept rows (their 2D box, 3D location and size); the other steps drop rows or add new
ones. :class:`PostprocessConfig` holds the settings; its defaults turn every step off.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from tracker.boxes import MAX_ABS_SCORE, BoxesCam
from tracker.errors import check_int, check_keys, check_number
from tracker.graph import MAX_GAP_FRAMES

#: The most frames a span setting may cover (velocity estimates, track extension, smoothing):
#: 2 s at KITTI's 10 Hz; a constant-velocity guess over longer is not worth making.
MAX_SPAN_FRAMES = 20
#: The longest ``min_track_length`` (10 s): a longer minimum drops nearly every track.
MAX_TRACK_LENGTH = 100


@dataclass(frozen=True)
class PostprocessConfig:
    """The output post-processing settings (:func:`postprocess_tracks`); the defaults leave the
    tracks as they are (``PostprocessConfig()`` is "off", the only such value).

    Every setting has a range, checked when made (a ConfigError names it): wide around every
    value a fit has chosen, narrow enough that no value makes absurd output
    (``extend_start_frames`` of a million extrapolated every track over the whole sequence).
    Frames are KITTI's 10 Hz.

    min_track_length:    output tracks need at least this many rows; 1..:data:`MAX_TRACK_LENGTH`.
    interpolate_max_gap: fill the frames skipped by links of gap <= this (0 = never);
                         0..:data:`~tracker.graph.MAX_GAP_FRAMES` (no link is longer).
    min_track_score:     output tracks need a mean detector score of at least this; None = keep
                         every track; else within +-:data:`~tracker.boxes.MAX_ABS_SCORE`.
    extend_start_frames: extrapolate long tracks this many frames before their first box;
                         0..:data:`MAX_SPAN_FRAMES` (the fit chooses 0-2).
    smooth_frames:       smooth each output box over its track's boxes within this many frames
                         (0 = never); 0..:data:`MAX_SPAN_FRAMES` (the fit chooses 0-1).
    """

    min_track_length: int = 1
    interpolate_max_gap: int = 0
    min_track_score: float | None = None
    extend_start_frames: int = 0
    smooth_frames: int = 0

    def __post_init__(self) -> None:
        """ConfigError naming the setting (``postprocess.NAME``) for a wrong type or range."""
        check_int("postprocess.min_track_length", self.min_track_length, 1, MAX_TRACK_LENGTH)
        check_int("postprocess.interpolate_max_gap", self.interpolate_max_gap, 0,
                  MAX_GAP_FRAMES)
        if self.min_track_score is not None:
            check_number("postprocess.min_track_score", self.min_track_score, -MAX_ABS_SCORE,
                         maximum=MAX_ABS_SCORE)
        check_int("postprocess.extend_start_frames", self.extend_start_frames, 0,
                  MAX_SPAN_FRAMES)
        check_int("postprocess.smooth_frames", self.smooth_frames, 0, MAX_SPAN_FRAMES)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Any) -> PostprocessConfig:
        """From :meth:`to_dict`'s form; ConfigError for an unknown key or a bad value."""
        return cls(**check_keys("postprocess settings", data, {f.name for f in fields(cls)}))


def postprocess_tracks(tracks: BoxesCam, config: PostprocessConfig,
                       num_frames: int | None = None) -> BoxesCam:
    """Drop short or weak tracks, fill short gaps, optionally extend track starts backwards,
    then optionally smooth.

    Args:
        tracks: boxes with ``track_id`` (at most one row per frame and id).
        config: the steps' settings (:class:`PostprocessConfig`):
            ``min_track_length``: tracks with fewer rows are dropped;
            ``min_track_score``: tracks whose mean detector score is below this are dropped;
            ``interpolate_max_gap``: a gap of g frames between consecutive rows of a track
            (g - 1 missing frames) is filled when g <= this. Location, size, 2D box and alpha
            are linear in the frame; the heading interpolates the short way round; the score
            is the lower of the two ends;
            ``extend_start_frames``: tracks of at least :data:`EXTEND_MIN_LENGTH` rows get this
            many boxes before their first one, extrapolated back at the velocity (3D and 2D
            box) between their first and third rows, within frames [0, num_frames). The
            detector tends to pick a car up (or score it high enough) a frame after it
            appears; on the train split one frame back was worth +0.25 MOTA, while extending
            track ends hurt;
            ``smooth_frames``: k > 0 replaces every row's 2D box and 3D location by a straight
            line fitted (least squares over the frame) to the rows of its track within k
            frames, evaluated at its frame (:func:`_smooth`; rows with fewer than three such
            rows are kept), and gives every row its track's median 3D size
            (:func:`_track_sizes`). The detector's boxes of a car jitter from frame to frame
            while the car moves smoothly and keeps its size; in 5-fold cross-validation on the
            train split k = 1 gave +0.26 MOTA and +0.8 points of MOTP (2D), and the median
            size +0.7 points of 3D MOTP (the 2D evaluation does not see sizes).
        num_frames: frames in the sequence (needed for ``extend_start_frames``).

    Returns:
        Frame-sorted boxes.
    """
    if len(tracks) == 0:
        return tracks
    # Memory: this runs on a whole sequence's tracks (200 bytes a row), so whole copies are
    # made only where rows change: none when no track is dropped, one for the output order.
    ids, index, counts = np.unique(tracks.track_id, return_inverse=True, return_counts=True)
    good = counts >= config.min_track_length
    if config.min_track_score is not None:
        good &= np.bincount(index, weights=tracks.score) / counts >= config.min_track_score
    good = good[index]
    del index
    if not good.all():
        tracks = tracks[good]
    parts = [tracks]
    if config.interpolate_max_gap >= 2 and len(tracks):
        parts.append(_interpolate_gaps(tracks, config.interpolate_max_gap))
    if config.extend_start_frames > 0 and len(tracks):
        if num_frames is None:
            raise ValueError("extend_start_frames needs num_frames")
        parts.append(_extend_starts(tracks, config.extend_start_frames, num_frames))
    # The output order (frame, then id) is taken before smoothing, which changes no frame or
    # id and gives every row the same values in any row order.
    order = np.lexsort((np.concatenate([p.track_id for p in parts]),
                        np.concatenate([p.frame for p in parts])))
    if len(parts) > 1 or not np.array_equal(order, np.arange(len(order))):
        tracks = BoxesCam.concatenate(parts, order=order)
    del parts, order
    if config.smooth_frames > 0 and len(tracks):
        tracks = _track_sizes(_smooth(tracks, config.smooth_frames))
    return tracks


def _smooth(tracks: BoxesCam, k: int) -> BoxesCam:
    """Local straight-line fit of each row's 2D box and 3D location over its track's rows within
    ``k`` frames (a track has at most one row per frame, so they are within ``k`` places of it
    in track-then-frame order). The fit's value at the row's own frame is a weighted sum of
    those rows, with weights (s2 - s1 x) / (s0 s2 - s1^2) from the sums s0, s1, s2 of 1, x, x^2
    over them (x: frame offset), so only two (N,) sums and the outputs are held at once: this
    runs on a whole sequence's tracks."""
    order = np.lexsort((tracks.frame, tracks.track_id))
    frame = tracks.frame[order].astype(np.float64)
    track = tracks.track_id[order]
    n = len(order)
    here = np.arange(n)

    def neighbours(d: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        j = np.clip(here + d, 0, n - 1)
        x = frame[j] - frame
        w = (here + d >= 0) & (here + d < n) & (track[j] == track) & (np.abs(x) <= k)
        return j, np.where(w, x, 0.0), w

    s0, s1, s2 = np.zeros(n), np.zeros(n), np.zeros(n)
    for d in range(-k, k + 1):
        _, x, w = neighbours(d)
        s0 += w
        s1 += x
        s2 += x * x
    det = s0 * s2 - s1 * s1
    fit = (s0 >= 3) & (det > 0)
    det[~fit] = 1.0
    box, xyz = tracks.box2d_px[order], tracks.xyz_cam_m[order]
    box_out, xyz_out = np.zeros_like(box), np.zeros_like(xyz)
    for d in range(-k, k + 1):
        j, x, w = neighbours(d)
        c = np.where(w & fit, (s2 - s1 * x) / det, 0.0)[:, None]
        box_out += c * box[j]
        xyz_out += c * xyz[j]
    # Rows without a fit, and any the fit turned inside out, keep their values.
    keep = ~fit | (box_out[:, 2] <= box_out[:, 0]) | (box_out[:, 3] <= box_out[:, 1])
    box_out[keep], xyz_out[keep] = box[keep], xyz[keep]
    box[order], xyz[order] = box_out, xyz_out           # back to the input's row order
    return tracks.replace(box2d_px=box, xyz_cam_m=xyz)


def _track_sizes(tracks: BoxesCam) -> BoxesCam:
    """Every row's height, width and length replaced by its track's median (each dimension on
    its own: rows sorted by track then value, the middle one or the mean of the two middle)."""
    hwl = np.empty_like(tracks.hwl_m)
    for d in range(3):
        values = tracks.hwl_m[:, d]
        order = np.lexsort((values, tracks.track_id))
        ids = tracks.track_id[order]
        start = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]])
        count = np.diff(np.r_[start, len(ids)])
        lo, hi = start + (count - 1) // 2, start + count // 2
        median = (values[order][lo] + values[order][hi]) / 2
        hwl[order, d] = np.repeat(median, count)
    return tracks.replace(hwl_m=hwl)


#: Tracks need this many rows before their start is extended (the velocity uses rows 1 and 3).
EXTEND_MIN_LENGTH = 5


def _extend_starts(tracks: BoxesCam, n_back: int, num_frames: int) -> BoxesCam:
    # Rows in track-then-frame order are addressed through ``order`` (no sorted copy).
    order = np.lexsort((tracks.frame, tracks.track_id))
    track_id, frames = tracks.track_id[order], tracks.frame[order]
    first = np.flatnonzero(np.r_[True, track_id[1:] != track_id[:-1]])
    length = np.diff(np.r_[first, len(order)])
    a = first[length >= EXTEND_MIN_LENGTH]
    b = a + 2
    k = np.repeat(np.arange(1, n_back + 1)[None], len(a), axis=0).ravel()
    a, b = np.repeat(a, n_back), np.repeat(b, n_back)
    frame = frames[a] - k
    keep = (frame >= 0) & (frame < num_frames)
    a, b, k, frame = a[keep], b[keep], k[keep].astype(np.float64), frame[keep]
    per_frame = 1.0 / (frames[b] - frames[a])
    ia, ib = order[a], order[b]

    def back(x: np.ndarray) -> np.ndarray:
        f = (k * per_frame).reshape((-1,) + (1,) * (x.ndim - 1))
        return x[ia] - f * (x[ib] - x[ia])

    return BoxesCam(
        frame=frame, track_id=tracks.track_id[ia], cls=tracks.cls[ia],
        truncation=np.full(len(a), -1.0), occlusion=np.full(len(a), -1, np.int64),
        alpha_rad=tracks.alpha_rad[ia], box2d_px=_not_inside_out(back(tracks.box2d_px)),
        hwl_m=tracks.hwl_m[ia], xyz_cam_m=back(tracks.xyz_cam_m),
        rotation_y_rad=tracks.rotation_y_rad[ia], score=tracks.score[ia],
    )


#: The narrowest image box an extrapolation leaves (pixels).
MIN_BOX_PX = 1.0


def _not_inside_out(box2d_px: np.ndarray) -> np.ndarray:
    """(M, 4) x1 y1 x2 y2 boxes with each side at least :data:`MIN_BOX_PX` long: a box
    extrapolated back from a shrinking one (a car entering at the image border) can come out
    inside out (x1 > x2), which no evaluation can match; such a side becomes MIN_BOX_PX around
    its centre. Boxes already proper are returned as they are, to the bit."""
    out = box2d_px.copy()
    for lo, hi in ((0, 2), (1, 3)):
        bad = out[:, hi] - out[:, lo] < MIN_BOX_PX
        centre = 0.5 * (out[bad, lo] + out[bad, hi])
        out[bad, lo], out[bad, hi] = centre - MIN_BOX_PX / 2, centre + MIN_BOX_PX / 2
    return out


def _interpolate_gaps(tracks: BoxesCam, max_gap: int) -> BoxesCam:
    # Rows in track-then-frame order are addressed through ``order`` (no sorted copy).
    order = np.lexsort((tracks.frame, tracks.track_id))
    track_id, frames = tracks.track_id[order], tracks.frame[order]
    same = track_id[1:] == track_id[:-1]
    gap = frames[1:] - frames[:-1]
    which = np.flatnonzero(same & (gap >= 2) & (gap <= max_gap))
    if len(which) == 0:
        return BoxesCam.empty()
    steps = gap[which] - 1
    a = np.repeat(which, steps)
    ia, ib = order[a], order[a + 1]
    k = np.concatenate([np.arange(1, s + 1) for s in steps]).astype(np.float64)
    frac = k / np.repeat(gap[which], steps)

    def lerp(x: np.ndarray) -> np.ndarray:
        f = frac.reshape((-1,) + (1,) * (x.ndim - 1))
        return x[ia] + f * (x[ib] - x[ia])

    yaw = tracks.rotation_y_rad
    dyaw = np.mod(yaw[ib] - yaw[ia] + np.pi, 2 * np.pi) - np.pi
    return BoxesCam(
        frame=frames[a] + k.astype(np.int64), track_id=track_id[a], cls=tracks.cls[ia],
        truncation=np.full(len(a), -1.0), occlusion=np.full(len(a), -1, np.int64),
        alpha_rad=lerp(tracks.alpha_rad), box2d_px=lerp(tracks.box2d_px),
        hwl_m=lerp(tracks.hwl_m), xyz_cam_m=lerp(tracks.xyz_cam_m),
        rotation_y_rad=yaw[ia] + frac * dyaw, score=np.minimum(tracks.score[ia],
                                                                tracks.score[ib]),
    )
