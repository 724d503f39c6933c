"""A frame's status against the HTML report's threshold, its words, error ratio and colour.

A frame is within the threshold (a pose, both errors below it), outside it (a
pose, not within) or not localized (no pose: the pose file's ``failed`` status,
or missing from the run); its colour follows max(t / t_threshold, r / r_threshold)
on a log scale. The frames panel (``evaluation.html_frames``) counts and lists the
statuses; the scene views (``evaluation.html_views``) colour by the ratio.
"""

from __future__ import annotations

import math

from reloc_cli.evaluation.errors import NOT_LOCALIZED, FrameError
from reloc_cli.evaluation.summary import Threshold
from reloc_cli.evaluation.svg import error_colour

STATUS_WITHIN, STATUS_OUTSIDE, STATUS_NOT_LOCALIZED = "within", "outside", NOT_LOCALIZED


def frame_status(e: FrameError, threshold: Threshold) -> str:
    """within: both errors below the threshold; outside: a pose, not within;
    not localized: no pose."""
    if e.failed:
        return STATUS_NOT_LOCALIZED
    if e.t_err_m < threshold.t_m and e.r_err_deg < threshold.r_deg:
        return STATUS_WITHIN
    return STATUS_OUTSIDE


def status_text(e: FrameError, threshold: Threshold) -> str:
    """``within 5cm, 5°``, ``outside 5cm, 5°`` or ``not localized (<reason>)``."""
    status = frame_status(e, threshold)
    if status == STATUS_NOT_LOCALIZED:
        return f"{status} ({e.reason})" if e.reason else status
    return f"{status} {threshold.display}"


def error_ratio(e: FrameError, threshold: Threshold) -> float:
    """max(t / t_threshold, r / r_threshold): 1 on the threshold, inf when not localized."""
    if e.failed:
        return math.inf
    return max(e.t_err_m / threshold.t_m, e.r_err_deg / threshold.r_deg)


def ratio_colour(ratio: float) -> str:
    """Green at 1/4 of the threshold or less, yellow on it, red at 4x or more."""
    if not math.isfinite(ratio):
        return error_colour(1.0)
    return error_colour((math.log2(max(ratio, 1e-9)) + 2.0) / 4.0)
