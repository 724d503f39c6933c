"""Training curves of a run folder, from its ``metrics.jsonl``.

One home for which logged metric goes in which panel; two renderings of the
panels: ``write_training_curves`` (a PNG through matplotlib, the ``plot``
extra; what ``reloc train`` writes as ``curves.png`` at each checkpoint) and
the HTML report's inline SVG (``evaluation.html_settings``).

Panels (each only when its metrics were logged):
- loss: the total loss and each term (single, multi, photo, tri, init), unweighted
  as ``compute_loss`` reports them, log scale;
- learning rate, log scale;
- accuracy: ``valid_share`` in percent (predictions in front of the camera and
  within 10 px of their pixel) and, with ``--val-frames``, the share of the
  validation frames within 5 cm and 5° (``val_5cm5deg``);
- median reprojection error (px), log scale;
- validation median errors (``val_median_t_m`` in cm, ``val_median_r_deg``), where
  validation ran (an infinite median, logged as null, is left out).
Stage changes (rep+init's init stage, the triangulated warm start) are given as
the iterations where the logged ``stage`` changes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from reloc_cli.atomic import atomic_path
from reloc_cli.evaluation.plots import require_matplotlib
from reloc_cli.training.run_folder import RunFolder

LOSS_TERMS = ("loss", "single", "multi", "photo", "tri", "init")


@dataclass(frozen=True)
class Series:
    name: str
    iterations: np.ndarray  # (N,) int
    values: np.ndarray  # (N,) float, NaN where a line lacks the metric


@dataclass(frozen=True)
class Panel:
    key: str
    title: str
    y_label: str
    log_y: bool
    series: tuple[Series, ...]


@dataclass(frozen=True)
class TrainingCurves:
    panels: tuple[Panel, ...]
    stage_changes: tuple[tuple[int, str], ...]  # (first iteration logged in a stage, stage)
    last_iteration: int


def _column(records: Sequence[dict[str, Any]], key: str, scale: float = 1.0) -> np.ndarray:
    out = []
    for r in records:
        v = r.get(key)
        out.append(float(v) * scale if isinstance(v, int | float) else math.nan)
    return np.asarray(out, dtype=float)


def _series(
    records: Sequence[dict[str, Any]], keys: Sequence[str], its: np.ndarray, scale: float = 1.0
) -> list[Series]:
    out = []
    for key in keys:
        values = _column(records, key, scale)
        if np.isfinite(values).any():
            out.append(Series(key, its, values))
    return out


def _named(series: list[Series], name: str) -> list[Series]:
    return [Series(name, s.iterations, s.values) for s in series]


def _positive(series: Sequence[Series]) -> bool:
    values = np.concatenate([s.values for s in series]) if series else np.zeros(0)
    finite = values[np.isfinite(values)]
    return bool(len(finite)) and bool((finite > 0).all())


def training_curves(records: Sequence[dict[str, Any]]) -> TrainingCurves:
    """The panels of a metrics log (records as ``RunFolder.metrics`` returns them)."""
    records = [r for r in records if isinstance(r.get("iteration"), int | float)]
    its = np.asarray([int(r["iteration"]) for r in records], dtype=np.int64)
    panels: list[Panel] = []
    loss = _series(records, LOSS_TERMS, its)
    if loss:
        panels.append(
            Panel("loss", "Loss (terms unweighted)", "loss", _positive(loss), tuple(loss))
        )
    lr = _series(records, ["lr"], its)
    if lr:
        panels.append(Panel("lr", "Learning rate", "lr", _positive(lr), tuple(lr)))
    acc = _named(_series(records, ["valid_share"], its, 100.0), "valid share")
    acc += _named(_series(records, ["val_5cm5deg"], its, 100.0), "validation within 5cm, 5°")
    if acc:
        panels.append(Panel("accuracy", "Accuracy", "%", False, tuple(acc)))
    rep = _series(records, ["median_reprojection_px"], its)
    if rep:
        rep = [Series("median reprojection", s.iterations, s.values) for s in rep]
        panels.append(Panel("reprojection", "Median reprojection error", "px", _positive(rep), tuple(rep)))  # fmt: skip
    val = _named(_series(records, ["val_median_t_m"], its, 100.0), "position (cm)")
    val += _named(_series(records, ["val_median_r_deg"], its), "rotation (°)")
    if val:
        panels.append(Panel("validation", "Validation median error", "cm, °", _positive(val), tuple(val)))  # fmt: skip
    changes: list[tuple[int, str]] = []
    previous = None
    for r in records:
        stage = r.get("stage")
        if isinstance(stage, str) and stage != previous:
            if previous is not None:
                changes.append((int(r["iteration"]), stage))
            previous = stage
    return TrainingCurves(tuple(panels), tuple(changes), int(its[-1]) if len(its) else 0)


def read_training_curves(run_dir: Path) -> TrainingCurves:
    """The curves of a run folder (no panels when it has no metrics log yet)."""
    return training_curves(RunFolder(run_dir).metrics())


def write_training_curves(run_dir: Path, path: Path | None = None) -> Path | None:
    """Write the run's curves as an image (default ``run_dir/curves.png``), atomically.

    Returns the path, or None when nothing has been logged yet. Needs matplotlib
    (a ConfigError with the install command otherwise).
    """
    curves = read_training_curves(run_dir)
    if not curves.panels:
        return None
    path = RunFolder(run_dir).curves_file if path is None else Path(path)
    figure, agg = require_matplotlib("training curves")
    n = len(curves.panels)
    cols = 2 if n > 1 else 1
    rows = math.ceil(n / cols)
    fig = figure.Figure(figsize=(5.2 * cols, 3.2 * rows), layout="constrained")
    agg.FigureCanvasAgg(fig)
    axes = np.atleast_1d(fig.subplots(rows, cols)).ravel()
    for ax, panel in zip(axes, curves.panels, strict=False):
        for i, s in enumerate(panel.series):
            keep = np.isfinite(s.values)
            ax.plot(s.iterations[keep], s.values[keep], label=s.name, color=f"C{i}", linewidth=1.2)
        if panel.log_y:
            ax.set_yscale("log")
        for it, stage in curves.stage_changes:
            ax.axvline(it, color="0.6", linestyle="--", linewidth=0.8)
            ax.annotate(stage, (it, 1.0), xycoords=("data", "axes fraction"), fontsize=7,
                        va="top", ha="left", color="0.4")  # fmt: skip
        ax.set_title(panel.title, fontsize=10)
        ax.set_xlabel("iteration")
        ax.set_ylabel(panel.y_label)
        ax.grid(True, alpha=0.3)
        if len(panel.series) > 1:
            ax.legend(fontsize=8)
    for ax in axes[n:]:
        ax.set_visible(False)
    fig.suptitle(f"{Path(run_dir).name}: training up to iteration {curves.last_iteration:,}")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=path.suffix.lstrip(".").lower() or "png", dpi=100)
    return path
