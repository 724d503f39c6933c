"""A frame's status against the HTML report's threshold, its error ratio and colour.

A frame is ok (within the threshold), failed (a pose outside it) or not localized
(no pose); its colour follows max(t / t_threshold, r / r_threshold) on a log
scale. The frames panel (``evaluation.html_frames``) counts and lists the
statuses; the scene views (``evaluation.html_views``) colour by the ratio.
"""

from __future__ import annotations

import math

from reloc_cli.evaluation.errors import FrameError
from reloc_cli.evaluation.summary import Threshold
from reloc_cli.evaluation.svg import error_colour

STATUS_OK, STATUS_FAILED, STATUS_NOT_LOCALIZED = "ok", "failed", "not localized"


def frame_status(e: FrameError, threshold: Threshold) -> str:
    """ok: within the threshold; failed: a pose outside it; not localized: no pose."""
    if e.failed:
        return STATUS_NOT_LOCALIZED
    if e.t_err_m < threshold.t_m and e.r_err_deg < threshold.r_deg:
        return STATUS_OK
    return STATUS_FAILED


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
