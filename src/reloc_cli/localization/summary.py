"""What `reloc localize` produced: the summary of a run and its JSON side file's content
(poses cam_from_world, quaternion w first, translation in metres, as the pose file)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from reloc_cli import __version__
from reloc_cli.localization.config import LocalizeConfig
from reloc_cli.localization.run_scene import NO_SCENE, RunScene
from reloc_cli.localization.step import UNREADABLE, FrameResult
from reloc_cli.model.inference import InferenceModel
from reloc_cli.training.config import TrainConfig

SIDE_FORMAT = "reloc-localize"
SIDE_VERSION = 1


@dataclass(frozen=True)
class LocalizeSummary:
    out: Path
    side_file: Path
    frames: list[FrameResult]

    @property
    def num_images(self) -> int:
        return len(self.frames)

    @property
    def num_solved(self) -> int:
        return sum(f.record.ok for f in self.frames)

    @property
    def num_failed(self) -> int:
        return self.num_images - self.num_solved

    @property
    def unreadable(self) -> list[FrameResult]:
        """Loose images that could not be read (written as failed, named in the summary)."""
        return [f for f in self.frames if f.reason == UNREADABLE]

    def _median(self, values: list[float]) -> float:
        return float(np.median(values)) if values else 0.0

    @property
    def median_network_ms(self) -> float:
        return self._median([f.network_ms for f in self.frames if f.reason != UNREADABLE])

    @property
    def median_solver_ms(self) -> float:
        return self._median([f.solver_ms for f in self.frames if f.reason != UNREADABLE])


def _training_settings(model: InferenceModel | None) -> dict[str, Any] | None:
    """The model's recipe, precision and active loss terms (with weights and steps)."""
    if model is None:
        return None
    try:
        config = TrainConfig.from_dict(model.config)
    except Exception:  # an older or foreign config: keep what is readable
        return {"recipe": model.config.get("recipe"), "loss": model.config.get("loss")}
    return {
        "recipe": config.recipe,
        "loss": config.loss,
        "precision": config.run.precision,
        "iterations": config.optim.iterations,
        "minutes": config.optim.minutes,
        "cap_minutes": config.optim.cap_minutes,
        "loss_terms": config.loss_terms(),
    }


def _intrinsics_meta(config: LocalizeConfig, run: RunScene) -> Any:
    if config.scene is not None:
        return "scene"
    if config.camera is not None:
        return {"camera": str(Path(config.camera).resolve())}
    if config.focal is not None:
        return {"focal": config.focal}
    if config.intrinsics is not None:
        return {"K": config.intrinsics}
    if run.record is not None:
        source = "cameras" if run.record.cameras else "training frames"
        return {"run_scene": str(run.record.path), "from": source, "dataset": run.record.dataset}
    return None


def _photometric_meta(
    config: LocalizeConfig, summary: LocalizeSummary, path: Path | None
) -> dict[str, Any] | None:
    tried = [f for f in summary.frames if f.refine]
    if config.method != "network" or not tried:
        return None
    return {
        "references": str(Path(path).resolve()) if path is not None else None,
        "refined": sum(f.refine == "refined" for f in tried),
        "kept_ransac_pose": sum(f.refine != "refined" for f in tried),
    }


def side_content(
    config: LocalizeConfig,
    model: InferenceModel | None,
    scene_name: str | None,
    summary: LocalizeSummary,
    total_s: float,
    device,
    method_info: dict[str, Any],
    run: RunScene = NO_SCENE,
    references: Path | None = None,
) -> dict[str, Any]:
    def finite(x: float) -> float | None:
        return float(x) if np.isfinite(x) else None

    return {
        "format": SIDE_FORMAT,
        "version": SIDE_VERSION,
        "reloc_version": __version__,
        "pose_file": summary.out.name,
        "poses": "cam_from_world, quaternion w first, translation in metres",
        "method": config.method,
        "model": str(Path(config.model).resolve()) if model is not None else None,
        "arch": model.arch if model is not None else None,
        "iteration": int(model.iteration) if model is not None else None,
        "loss_spec": model.loss_spec if model is not None else None,
        "model_image_height": int(model.image_height) if model is not None else None,
        "training": _training_settings(model),
        "sift_map": method_info or None,
        "scene": str(Path(config.scene).resolve()) if config.scene is not None else None,
        "split": config.split if config.scene is not None else None,
        "scene_name": scene_name
        if scene_name is not None
        else (model.scene_name if model is not None else None),
        "intrinsics": _intrinsics_meta(config, run),
        "run_scene": str(run.record.path) if run.record is not None else None,
        "solver": config.solver,
        "solver_options": config.solver_options.to_dict(),
        "photometric": _photometric_meta(config, summary, references),
        "seed": config.seed,
        "device": str(device) if device is not None else "cpu",
        "batch_size": config.batch_size,
        "counts": {
            "images": summary.num_images,
            "solved": summary.num_solved,
            "failed": summary.num_failed,
        },
        "timing": {
            "total_s": round(total_s, 3),
            "median_network_ms": round(summary.median_network_ms, 3),
            "median_solver_ms": round(summary.median_solver_ms, 3),
        },
        "frames": [
            {
                "name": f.record.name,
                "status": "ok" if f.record.ok else "failed",
                "reason": f.reason or None,
                "detail": f.detail or None,
                "inliers": f.record.inliers,
                "valid_points": f.valid_points,
                "input_size": list(f.input_size),
                "network_ms": finite(round(f.network_ms, 3)),
                "solver_ms": finite(round(f.solver_ms, 3)),
                "refine": f.refine or None,
                "refine_ms": finite(round(f.refine_ms, 3)),
            }
            for f in summary.frames
        ],
    }
