"""Per-frame pose errors of one run against ground truth.

Every ground-truth frame yields exactly one FrameError: a localized frame its
translation error (distance of camera centres, metres) and rotation error
(angle of R_est R_gt^T, degrees) from ``geometry.pose_errors``; a frame the run
marked as failed, or one the run does not list at all, is ``failed`` with
infinite errors, so that it counts against every threshold and every median.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from reloc_cli.errors import InputError
from reloc_cli.geometry import pose_errors
from reloc_cli.localization.pose_file import PoseRecord

MISSING = "missing"
"""The reason of a ground-truth frame that the run does not list."""

NOT_LOCALIZED = "not localized"
"""What the report calls a ``failed`` frame: no pose (the pose file's ``failed`` status,
or missing from the run); a frame with a pose is within or outside a threshold."""


@dataclass(frozen=True)
class FrameError:
    """The error of one ground-truth frame; ``failed`` frames have infinite errors.

    reason: empty for a localized frame, the solver's reason (``failed:<reason>``
    without the prefix) for a failed one, ``missing`` for a frame absent from the run.
    """

    scene: str
    name: str
    t_err_m: float
    r_err_deg: float
    failed: bool
    reason: str = ""

    @property
    def missing(self) -> bool:
        return self.failed and self.reason == MISSING


def failure_reason(status: str) -> str:
    """``failed:too-few-points`` -> ``too-few-points``; any other status is kept whole."""
    return status.split(":", 1)[1] if status.startswith("failed:") and ":" in status else status


def line_of(path: Path, name: str, occurrence: int = 1) -> int | None:
    """1-based line of the ``occurrence``-th record called ``name`` in a pose file."""
    seen = 0
    try:
        lines = Path(path).read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError:
        return None
    for lineno, line in enumerate(lines, start=1):
        parts = line.split()
        if parts and not parts[0].startswith("#") and parts[0] == name:
            seen += 1
            if seen == occurrence:
                return lineno
    return None


def check_unique(records: Iterable[PoseRecord], source: Path | None = None) -> None:
    """A run listing a frame twice is ambiguous: an InputError naming the second line."""
    seen: set[str] = set()
    for rec in records:
        if rec.name in seen:
            line = line_of(source, rec.name, 2) if source is not None else None
            raise InputError(f"frame {rec.name!r} is listed twice", source, line)
        seen.add(rec.name)


def frame_errors(
    records: list[PoseRecord],
    gt_cam_from_world: dict[str, np.ndarray],
    scene: str,
    *,
    source: Path | None = None,
    allow_extra: bool = False,
) -> list[FrameError]:
    """One FrameError per ground-truth frame, in the ground truth's order.

    records: the run's poses (cam_from_world, None for a failed frame).
    gt_cam_from_world: frame name -> (4, 4) true cam_from_world.
    source: the pose file the records came from, named in errors.
    allow_extra: ignore records whose name is not in the ground truth instead of
        raising an InputError that names the first such line.
    """
    check_unique(records, source)
    by_name = {rec.name: rec for rec in records}
    if not allow_extra:
        for rec in records:
            if rec.name not in gt_cam_from_world:
                line = line_of(source, rec.name) if source is not None else None
                raise InputError(
                    f"frame {rec.name!r} is not in the ground truth of scene {scene!r}",
                    source,
                    line,
                )
    out = []
    for name, gt in gt_cam_from_world.items():
        rec = by_name.get(name)
        if rec is None:
            out.append(FrameError(scene, name, math.inf, math.inf, True, MISSING))
        elif rec.cam_from_world is None:
            reason = failure_reason(rec.status) or "failed"
            out.append(FrameError(scene, name, math.inf, math.inf, True, reason))
        else:
            t_err, r_err = pose_errors(rec.cam_from_world, gt)
            out.append(FrameError(scene, name, t_err, r_err, False, ""))
    return out
