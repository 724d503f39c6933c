"""Per-scene and pooled ("Complete") statistics of a run's frame errors.

Rules (docs/report.md):
- A frame is within a threshold when it was localized and both its translation
  and rotation errors are strictly below the threshold (the DSAC*/ACE test).
- Failed and missing frames have infinite errors: they are never within a
  threshold and they sort last in a median, so the median of [1, 3, inf] is 3
  and the median of [1, inf] is inf (the mean of the two middle values).
- "Complete" pools every frame of every scene: it is the share of all frames,
  not the mean of the scenes' shares.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from reloc_cli.errors import ConfigError
from reloc_cli.evaluation.errors import FrameError

COMPLETE = "Complete"


@dataclass(frozen=True)
class Threshold:
    """A pose accuracy threshold: translation in metres, rotation in degrees."""

    t_m: float
    r_deg: float
    label: str

    @property
    def display(self) -> str:
        """``5cm, 5°`` for tables (the label stays ASCII for csv/json keys)."""
        dist, angle = self.label.split(",")
        return f"{dist}, {angle.removesuffix('deg')}°"


DEFAULT_THRESHOLD = Threshold(0.05, 5.0, "5cm,5deg")

_UNIT_M = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}
_NUMBER = r"(\d+(?:\.\d*)?|\.\d+)"
_THRESHOLD_RE = re.compile(rf"^{_NUMBER}(mm|cm|m),{_NUMBER}(deg|°)$")


def parse_threshold(token: str) -> Threshold:
    """``2cm,2deg`` -> Threshold(0.02, 2.0, "2cm,2deg"). Units: mm, cm, m and deg (or °)."""
    match = _THRESHOLD_RE.match(token.strip())
    if match is None:
        raise ConfigError(
            f"bad threshold {token!r}: expected <distance>mm|cm|m,<angle>deg, e.g. 2cm,2deg"
        )
    dist, unit, angle, _ = match.groups()
    t, r = float(dist), float(angle)
    if t <= 0 or r <= 0:
        raise ConfigError(f"bad threshold {token!r}: distance and angle must be positive")
    return Threshold(t * _UNIT_M[unit], r, f"{_trim(t)}{unit},{_trim(r)}deg")


def _trim(value: float) -> str:
    return f"{value:g}"


def looks_like_threshold(token: str) -> bool:
    return _THRESHOLD_RE.match(token.strip()) is not None


def parse_thresholds(values: Iterable[str]) -> list[Threshold]:
    """Parse option values, each holding one or more thresholds separated by spaces or ';'.

    Duplicates (by value) are dropped, keeping the first.
    """
    out: list[Threshold] = []
    for value in values:
        for token in re.split(r"[\s;]+", value.strip()):
            if not token:
                continue
            thr = parse_threshold(token)
            if all((t.t_m, t.r_deg) != (thr.t_m, thr.r_deg) for t in out):
                out.append(thr)
    return out


def with_default(extra: Sequence[Threshold]) -> tuple[Threshold, ...]:
    """The paper's 5cm/5° first, then the extra thresholds not equal to it."""
    rest = [
        t for t in extra if (t.t_m, t.r_deg) != (DEFAULT_THRESHOLD.t_m, DEFAULT_THRESHOLD.r_deg)
    ]
    return (DEFAULT_THRESHOLD, *rest)


def median(values: Sequence[float]) -> float:
    """Median with infinite values sorted last; an even count averages the middle two."""
    if not values:
        return math.nan
    ordered = sorted(values)
    mid = len(ordered) // 2
    if len(ordered) % 2:
        return ordered[mid]
    lo, hi = ordered[mid - 1], ordered[mid]
    return math.inf if math.isinf(hi) else (lo + hi) / 2.0


@dataclass(frozen=True)
class SceneStats:
    """Statistics of one scene (or of the pooled Complete set).

    failed counts every frame without a pose (solver failures and missing frames);
    missing is the part of them that the run does not list at all.
    within: per threshold, the number of frames within it.
    """

    scene: str
    frames: int
    failed: int
    missing: int
    median_t_m: float
    median_r_deg: float
    within: tuple[int, ...]

    def within_pct(self, i: int = 0) -> float:
        return 100.0 * self.within[i] / self.frames if self.frames else math.nan


@dataclass(frozen=True)
class RunSummary:
    thresholds: tuple[Threshold, ...]
    scenes: tuple[SceneStats, ...]
    complete: SceneStats

    def scene(self, name: str) -> SceneStats:
        for stats in self.scenes:
            if stats.scene == name:
                return stats
        raise KeyError(name)


def _stats(scene: str, errors: Sequence[FrameError], thresholds: Sequence[Threshold]) -> SceneStats:
    within = tuple(
        sum(1 for e in errors if not e.failed and e.t_err_m < t.t_m and e.r_err_deg < t.r_deg)
        for t in thresholds
    )
    return SceneStats(
        scene=scene,
        frames=len(errors),
        failed=sum(e.failed for e in errors),
        missing=sum(e.missing for e in errors),
        median_t_m=median([e.t_err_m for e in errors]),
        median_r_deg=median([e.r_err_deg for e in errors]),
        within=within,
    )


def summarize(errors: list[FrameError], thresholds: Sequence[Threshold]) -> RunSummary:
    """Per-scene statistics in order of first appearance, plus the pooled Complete set."""
    if not errors:
        raise ValueError("summarize needs at least one frame error")
    if not thresholds:
        raise ValueError("summarize needs at least one threshold")
    by_scene: dict[str, list[FrameError]] = {}
    for err in errors:
        by_scene.setdefault(err.scene, []).append(err)
    scenes = tuple(_stats(name, errs, thresholds) for name, errs in by_scene.items())
    return RunSummary(tuple(thresholds), scenes, _stats(COMPLETE, errors, thresholds))
