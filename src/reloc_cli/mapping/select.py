"""Choosing the frames of a video that `reloc map` reconstructs from.

1. Sampling: the video is cut into intervals of ``every`` decoded frames (or of
   1 / ``fps`` seconds); each interval's candidate is its sharpest frame, so a
   sampling rate never lands on a blurred frame when a sharp one is next to it.
2. Blank: a candidate whose grey levels barely vary (std < ``BLANK_STD``: black,
   white or uniform frames) is rejected.
3. Blur: sharpness is the variance of the Laplacian of the grey image at a
   working size of ``WORK_SIDE`` pixels on the longer side. A candidate is
   blurred when its sharpness is below ``blur_ratio`` x the median sharpness of
   the candidates around it (``BLUR_WINDOW`` of them): the threshold follows the
   clip's own distribution, which changes with what the camera looks at.
4. Near-duplicates: corners of the last kept frame are tracked (pyramidal
   Lucas-Kanade) into the candidate at ``MOTION_SIDE`` pixels; a candidate whose
   median image motion is under ``min_motion`` x the image diagonal is rejected
   (the camera barely moved). Too few tracked corners count as enough motion.
5. ``max_frames``: the survivors are thinned evenly in time to at most this many.

Each rejection is counted; the counts go into the map's summary.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from reloc_cli.mapping.config import SelectionOptions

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


def interval_of(index: int, timestamp_s: float, options: SelectionOptions) -> int:
    """The sampling interval a decoded frame falls in."""
    if options.fps is not None:
        return int(np.floor(timestamp_s * options.fps + 1e-9))
    return index // (options.every or 1)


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
