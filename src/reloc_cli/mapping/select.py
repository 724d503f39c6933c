"""Choosing the frames of a video that `reloc map` reconstructs from.

1. Sampling: the video is cut into intervals of ``every`` decoded frames (or of
   1 / ``fps`` seconds; by default 1 / ``CANDIDATE_FPS``); each interval's candidate
   is its sharpest frame, so a sampling rate never lands on a blurred frame when a
   sharp one is next to it.
2. Blank: a candidate whose grey levels barely vary (std < ``BLANK_STD``: black,
   white or uniform frames) is rejected.
3. Blur: sharpness is the variance of the Laplacian of the grey image at a
   working size of ``WORK_SIDE`` pixels on the longer side. A candidate is
   blurred when its sharpness is below ``blur_ratio`` x the median sharpness of
   the candidates around it (``BLUR_WINDOW`` of them): the threshold follows the
   clip's own distribution, which changes with what the camera looks at.
4. By default (no --fps or --every), **motion and overlap**: corners of the last kept
   frame (``MAX_CORNERS``, at ``MOTION_SIDE`` pixels) are tracked from candidate to
   candidate (pyramidal Lucas-Kanade, kept where the backward track returns within
   ``FB_MAX_PX``); when the share still tracked and in view would fall under
   ``keep_overlap``, the last candidate before that is kept and the tracking starts
   again from it. So a slow stretch gives few frames and a fast turn many, each
   overlapping the previous kept one by about ``keep_overlap``. A candidate with too
   few corners to measure is kept.
   With a fixed rate (--fps, --every), **near-duplicates** instead: corners of the
   last kept frame are tracked into the candidate; a candidate whose median image
   motion is under ``min_motion`` x the image diagonal is rejected (the camera
   barely moved). Too few tracked corners count as enough motion.
5. ``max_frames``: the survivors are thinned evenly in time to at most this many.

Each rejection is counted; the counts go into the map's summary.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from reloc_cli.mapping.config import CANDIDATE_FPS, SelectionOptions

WORK_SIDE = 640
"""Longer side (px) of the grey image the sharpness is measured on (independent of resolution)."""
MOTION_SIDE = 320
"""Longer side (px) of the thumbnails the image motion is measured on."""
BLANK_STD = 3.0
"""Grey-level standard deviation (0-255) under which a frame is blank."""
BLUR_WINDOW = 15
"""Candidates in the rolling median the blur threshold is relative to."""
MIN_TRACKED = 20
"""Fewest tracked corners for a motion measurement; fewer: the motion is taken as large."""
MAX_CORNERS = 300
FB_MAX_PX = 1.0
"""A corner's forward-backward tracking error (thumbnail pixels) over which it is lost."""


@dataclass
class Candidate:
    index: int
    timestamp_s: float
    sharpness: float
    blank: bool
    thumb: np.ndarray | None = field(default=None, repr=False)
    """Grey thumbnail (MOTION_SIDE on the longer side), for the duplicate test."""


@dataclass
class SelectionCounts:
    decoded: int = 0
    candidates: int = 0
    blank: int = 0
    blurred: int = 0
    duplicates: int = 0
    thinned: int = 0
    kept: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(vars(self))


def _grey(image: np.ndarray, side: int) -> np.ndarray:
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    h, w = grey.shape
    s = side / max(h, w)
    if s < 1.0:
        grey = cv2.resize(grey, (max(1, round(w * s)), max(1, round(h * s))), cv2.INTER_AREA)
    return grey


def sharpness(image: np.ndarray) -> tuple[float, bool]:
    """(variance of the Laplacian at WORK_SIDE, blank?) of a BGR or grey image."""
    grey = _grey(image, WORK_SIDE)
    blank = float(grey.std()) < BLANK_STD
    return float(cv2.Laplacian(grey, cv2.CV_64F).var()), blank


def thumbnail(image: np.ndarray) -> np.ndarray:
    """The grey thumbnail the duplicate test compares."""
    return _grey(image, MOTION_SIDE)


def interval_of(
    index: int, timestamp_s: float, options: SelectionOptions, timed: bool = True
) -> int:
    """The sampling interval a decoded frame falls in (by default 1 / CANDIDATE_FPS s,
    or each frame of a video without a frame rate: ``timed`` False)."""
    if options.every is not None:
        return index // options.every
    if options.fps is None and not timed:
        return index
    fps = options.fps if options.fps is not None else CANDIDATE_FPS
    return int(np.floor(timestamp_s * fps + 1e-9))


def blurred_mask(sharpness_N: np.ndarray, ratio: float, window: int = BLUR_WINDOW) -> np.ndarray:
    """True where a value is under ``ratio`` x the median of the ``window`` values around it."""
    n = len(sharpness_N)
    if ratio <= 0 or n == 0:
        return np.zeros(n, bool)
    half = window // 2
    out = np.zeros(n, bool)
    for i in range(n):
        lo, hi = max(0, i - half), min(n, i + half + 1)
        out[i] = sharpness_N[i] < ratio * float(np.median(sharpness_N[lo:hi]))
    return out


def image_motion(previous_grey: np.ndarray, grey: np.ndarray) -> float | None:
    """Median corner displacement from ``previous_grey`` to ``grey`` over the image diagonal.

    None when too few corners could be tracked (a textureless or very different view).
    """
    corners = cv2.goodFeaturesToTrack(previous_grey, 200, 0.01, 6)
    if corners is None or len(corners) < MIN_TRACKED:
        return None
    moved, status, _ = cv2.calcOpticalFlowPyrLK(previous_grey, grey, corners, None)
    ok = status.reshape(-1) == 1
    if ok.sum() < MIN_TRACKED:
        return None
    shift = np.linalg.norm((moved - corners).reshape(-1, 2)[ok], axis=1)
    h, w = grey.shape
    return float(np.median(shift) / np.hypot(w, h))


def _in_view(points_N2: np.ndarray, grey: np.ndarray) -> np.ndarray:
    h, w = grey.shape
    x, y = points_N2[:, 0], points_N2[:, 1]
    return (x >= 0) & (y >= 0) & (x <= w - 1) & (y <= h - 1)


def _track(previous: np.ndarray, grey: np.ndarray, points_N12: np.ndarray):
    """Points tracked from ``previous`` into ``grey`` and which of them held
    (found, in view, back within FB_MAX_PX)."""
    moved, status, _ = cv2.calcOpticalFlowPyrLK(previous, grey, points_N12, None)
    back, status_back, _ = cv2.calcOpticalFlowPyrLK(grey, previous, moved, None)
    fb = np.linalg.norm((back - points_N12).reshape(-1, 2), axis=1)
    ok = (status.reshape(-1) == 1) & (status_back.reshape(-1) == 1) & (fb < FB_MAX_PX)
    return moved, ok & _in_view(moved.reshape(-1, 2), grey)


def keyframes(thumbs: list[np.ndarray], keep_overlap: float) -> list[int]:
    """Positions of the frames kept by motion and overlap (step 4 of the module docstring)."""
    if not thumbs:
        return []
    kept = [0]
    start = 0
    while start < len(thumbs) - 1:
        corners = cv2.goodFeaturesToTrack(thumbs[start], MAX_CORNERS, 0.01, 6)
        if corners is None or len(corners) < MIN_TRACKED:
            start += 1  # nothing to measure: keep the next candidate
            kept.append(start)
            continue
        points, initial, previous = corners, len(corners), thumbs[start]
        last_good = start
        for i in range(start + 1, len(thumbs)):
            moved, ok = _track(previous, thumbs[i], points)
            if ok.sum() < keep_overlap * initial:
                break
            points, previous, last_good = moved[ok], thumbs[i], i
        else:
            if last_good != kept[-1]:
                kept.append(last_good)
            break
        start = last_good if last_good > start else start + 1
        kept.append(start)
    return kept


def thin_evenly(count: int, max_count: int | None) -> np.ndarray:
    """Indices of at most ``max_count`` of ``count`` items, spread evenly (first and last kept)."""
    if max_count is None or count <= max_count:
        return np.arange(count)
    return np.unique(np.round(np.linspace(0, count - 1, max_count)).astype(int))


def choose(
    candidates: list[Candidate], options: SelectionOptions
) -> tuple[list[int], SelectionCounts]:
    """Positions (in ``candidates``) of the frames to keep, and the rejection counts.

    Candidates need ``thumb`` (``thumbnail(image)``) for the duplicate test.
    """
    counts = SelectionCounts(candidates=len(candidates))
    usable = [i for i, c in enumerate(candidates) if not c.blank]
    counts.blank = len(candidates) - len(usable)
    s = np.array([candidates[i].sharpness for i in usable], np.float64)
    blurred = blurred_mask(s, options.blur_ratio)
    counts.blurred = int(blurred.sum())
    sharp = [i for i, b in zip(usable, blurred, strict=True) if not b]
    kept: list[int] = []
    previous = None
    by_motion = options.fps is None and options.every is None
    if by_motion and all(candidates[i].thumb is not None for i in sharp):
        kept = [
            sharp[j] for j in keyframes([candidates[i].thumb for i in sharp], options.keep_overlap)
        ]
        counts.duplicates = len(sharp) - len(kept)
        sharp = []
    for i in sharp:
        grey = candidates[i].thumb
        if previous is not None and grey is not None and options.min_motion > 0:
            motion = image_motion(previous, grey)
            if motion is not None and motion < options.min_motion:
                counts.duplicates += 1
                continue
        kept.append(i)
        previous = grey
    chosen = [kept[j] for j in thin_evenly(len(kept), options.max_frames)]
    counts.thinned = len(kept) - len(chosen)
    counts.kept = len(chosen)
    return chosen, counts
