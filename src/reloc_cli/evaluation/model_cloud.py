"""A model's point cloud for the HTML report's scene views: the inliers of the final
poses of a few test frames, predicted by the network (``export.points``)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from reloc_cli.errors import CheckpointError, ConfigError, RelocError
from reloc_cli.evaluation.html_views import CloudPoints
from reloc_cli.evaluation.report import Report
from reloc_cli.export.points import predict_scene_points, stack_points
from reloc_cli.model.inference import ModelLoader
from reloc_cli.progress import SILENT, ProgressSink
from reloc_cli.solver.base import SolverOptions
from reloc_cli.training.checkpoint import read_checkpoint
from reloc_cli.training.run_folder import RunFolder

MAX_CLOUD_POINTS = 2500


def cloud_points(frames, max_points: int = MAX_CLOUD_POINTS, seed: int = 0) -> CloudPoints:
    """The inliers of FramePoints (``export.points``), subsampled to ``max_points``."""
    xyz, rgb = stack_points(frames, inliers_only=True)
    if len(xyz) > max_points:
        keep = np.sort(np.random.default_rng(seed).choice(len(xyz), max_points, replace=False))
        xyz, rgb = xyz[keep], rgb[keep]
    return CloudPoints(xyz, rgb, tuple(f.name for f in frames))


def _model_scene_name(model: Path) -> str | None:
    try:
        return str(RunFolder.of(model).stored().meta["scene_name"])
    except (CheckpointError, KeyError):
        return str(read_checkpoint(model)["meta"]["scene_name"])


def model_cloud(
    report: Report,
    model: Path,
    frames: int = 4,
    device: str = "auto",
    progress: ProgressSink = SILENT,
    model_loader: ModelLoader | None = None,
) -> dict[str, CloudPoints]:
    """The point cloud of ``model`` for the scene it was trained on: the final poses'
    inliers of ``frames`` test frames spread over the split, with the solver settings
    of the first run's side file (so the inliers are those of its poses).
    progress: ``predict_scene_points``' task ``predict``.
    model_loader: reads ``model`` (None: ``localize``'s default)."""
    scenes = [gt for gt in report.ground_truth if gt.frames and gt.split is not None]
    if not scenes:
        raise ConfigError("--model needs a scene file (--scene) to take test images from")
    gt = scenes[0]
    if len(scenes) > 1:
        name = _model_scene_name(Path(model))
        match = [g for g in scenes if g.scene == name]
        if not match:
            raise ConfigError(
                f"--model was trained on scene {name!r}, which is not among the scenes "
                f"{', '.join(g.scene for g in scenes)}"
            )
        gt = match[0]
    names = list(gt.cam_from_world)
    picks = sorted(
        {round(float(x)) for x in np.linspace(0, len(names) - 1, min(frames, len(names)))}
    )
    side: Mapping[str, Any] = {}
    for run in report.runs:
        src = run.scene_sources.get(gt.scene)
        if src is not None and src.meta:
            side = src.meta
            break
    recorded = dict(side.get("solver_options") or {})
    if recorded and "adaptive_refine" not in recorded:
        recorded["adaptive_refine"] = False  # localized before the option existed
    try:
        options = SolverOptions(**recorded)
    except (TypeError, RelocError):
        options = SolverOptions()
    predicted = predict_scene_points(
        Path(model),
        gt.source,
        gt.split or "test",
        frames=[names[i] for i in picks],
        device=device,
        solver=str(side.get("solver") or "ours"),
        solver_options=options,
        seed=int(side.get("seed") or 0),
        progress=progress,
        model_loader=model_loader,
    )
    return {gt.scene: cloud_points(predicted)}
