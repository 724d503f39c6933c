"""`reloc localize` as a library: images -> network -> RANSAC -> pose file + JSON side file.

This module is the driver: it checks the inputs and outputs, batches the queries
by network input size, runs each through the per-image step
(``localization.step``: network, solver, photometric refinement; or the SIFT
baseline), and writes the pose file and its JSON side file. How an image meets
the network (resizing, K, output cells) is ``model.inference``'s.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from reloc_cli import __version__
from reloc_cli.atomic import write_text_atomic
from reloc_cli.devices import resolve_device
from reloc_cli.errors import ConfigError, InputError
from reloc_cli.grid import input_size
from reloc_cli.localization import sift_baseline as sb
from reloc_cli.localization.config import LocalizeConfig, check_config, side_file_path
from reloc_cli.localization.inputs import QueryImage, loose_images, scene_images
from reloc_cli.localization.output_checks import check_pose_outputs
from reloc_cli.localization.photometric import PhotometricRefiner
from reloc_cli.localization.pose_file import write_pose_file
from reloc_cli.localization.run_scene import (
    NO_SCENE,
    RunScene,
    check_scene_flag,
    read_run_scene,
    run_references,
)
from reloc_cli.localization.step import (
    FrameResult,
    ImageLoader,
    default_image_loader,
    default_model_loader,
    localize_batch,
    require_model,
    sift_frame,
)
from reloc_cli.model.inference import InferenceModel, ModelLoader
from reloc_cli.progress import SILENT, ProgressSink, running
from reloc_cli.scene.io import load_scene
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
    def median_network_ms(self) -> float:
        return float(np.median([f.network_ms for f in self.frames])) if self.frames else 0.0

    @property
    def median_solver_ms(self) -> float:
        return float(np.median([f.solver_ms for f in self.frames])) if self.frames else 0.0


def _queries(config: LocalizeConfig, run: RunScene) -> tuple[list[QueryImage], str | None]:
    if config.scene is not None:
        if config.images:
            raise ConfigError("pass images or --scene, not both")
        if config.focal is not None or config.intrinsics is not None or config.camera is not None:
            raise ConfigError(
                "--focal / --K / --camera are for loose images; a scene has its own intrinsics"
            )
        queries, name = scene_images(config.scene, config.split)
        return queries[:: config.every], name
    if not config.images:
        raise ConfigError("nothing to localize: pass image files, folders or globs, or --scene")
    queries = loose_images(config.images, config.focal, config.intrinsics, config.camera, run)
    return queries, None


def _batches(queries: list[QueryImage], image_height: int, batch_size: int) -> Iterator[list[int]]:
    """Indices of consecutive queries sharing one network input size, batch_size at most."""
    batch: list[int] = []
    size = None
    for i, q in enumerate(queries):
        s = input_size(q.width, q.height, image_height)
        if batch and (s != size or len(batch) == batch_size):
            yield batch
            batch = []
        batch.append(i)
        size = s
    if batch:
        yield batch


def localize(
    config: LocalizeConfig,
    progress: ProgressSink = SILENT,
    *,
    model_loader: ModelLoader | None = None,
    image_loader: ImageLoader | None = None,
) -> LocalizeSummary:
    """Localize every query image; write the pose file and its JSON side file.

    progress: task ``localize``, one unit a query, info ``solved`` (queries solved so far).
    model_loader: reads ``config.model`` (default ``default_model_loader``), called only
    once every input and output has been checked; image_loader: reads each query image
    (default ``default_image_loader``).
    """
    load_image = image_loader or default_image_loader

    check_config(config)
    run = read_run_scene(config.model) if config.method == "network" else NO_SCENE
    check_scene_flag(run, config.scene, config.other_scene)
    queries, scene_name = _queries(config, run)
    references = references_path(config, run)
    check_pose_outputs(
        config.out,
        side_file_path(config.out),
        config.scene,
        config.model,
        [q.path for q in queries],
    )
    for q in queries:
        if any(ch.isspace() for ch in q.name):
            raise InputError(f"frame name {q.name!r} has spaces (the pose file is space separated)")
    t_start = time.perf_counter()
    with running(progress, "localize", len(queries), solved=0):

        def done(n_solved: int) -> None:
            progress.update("localize", advance=1, solved=n_solved)

        if config.method == "sift":
            frames, method_info = _localize_sift(config, queries, done, load_image)
            model, device = None, None
        else:
            path = require_model(config.model)
            device = resolve_device(config.device)
            model = (model_loader or default_model_loader)(path, device)
            frames = _localize_network(config, queries, model, done, load_image, references)
            method_info = {}
    summary = LocalizeSummary(Path(config.out), side_file_path(config.out), frames)
    total_s = time.perf_counter() - t_start
    write_pose_file(summary.out, [f.record for f in frames])
    side = _side_content(
        config, model, scene_name, summary, total_s, device, method_info, run, references
    )
    write_text_atomic(summary.side_file, json.dumps(side, indent=2, allow_nan=False) + "\n")
    return summary


def _localize_network(
    config: LocalizeConfig,
    queries: list[QueryImage],
    model: InferenceModel,
    done,
    load_image: ImageLoader,
    references: Path | None = None,
) -> list[FrameResult]:
    results: list[FrameResult | None] = [None] * len(queries)
    solved = 0
    refiner = photometric_refiner(config, references)
    for batch in _batches(queries, model.image_height, config.batch_size):
        steps = localize_batch(
            model,
            [queries[i] for i in batch],
            batch,
            load_image,
            solver=config.solver,
            options=config.solver_options,
            seed=config.seed,
            refiner=refiner,
        )
        for i, (_, res) in zip(batch, steps, strict=True):
            results[i] = res
            solved += res.record.ok
            done(solved)
    return [r for r in results if r is not None]


def references_path(config: LocalizeConfig, run: RunScene = NO_SCENE) -> Path | None:
    """The scene whose training frames refine the poses: ``--references``, else
    ``--scene``, else (loose images) the scene the run was trained on; None when the
    refinement is off. A run's scene that was moved or changed is an InputError."""
    if not config.photometric or config.method != "network":
        return None
    if config.references is not None:
        return Path(config.references)
    if config.scene is not None:
        return Path(config.scene)
    return run_references(run)


def photometric_refiner(
    config: LocalizeConfig, references: Path | None = None
) -> PhotometricRefiner | None:
    """The refiner over ``references`` (default: ``references_path(config)``), or None
    when off or when that scene has no dense depth; an explicit ``--references``
    without dense depth is an error."""
    path = references if references is not None else references_path(config)
    if not config.photometric or path is None:
        return None
    scene = load_scene(path)
    if scene.dense is None or len(scene.dense.frames_F) == 0:
        if config.references is not None:
            raise InputError(
                "scene file has no dense depth to refine poses with: run `reloc prepare` "
                "again (with --dense, the default)",
                path,
            )
        return None
    return PhotometricRefiner(scene.frames, scene.dense, seed=config.seed)


def _localize_sift(
    config: LocalizeConfig, queries: list[QueryImage], done, load_image: ImageLoader
) -> tuple[list[FrameResult], dict[str, Any]]:
    if config.scene is None:  # check_config refuses this first
        raise ConfigError("--method sift localizes the frames of a prepared scene: pass --scene")
    scene = load_scene(config.scene)
    workdir = sb.workdir_of(scene.provenance, config.workdir)
    colmap_options = scene.provenance.get("options", {}).get("colmap", {})
    sift_map = sb.load_sift_map(workdir, colmap_options)
    extractor = sb.SiftExtractor(sift_map)
    results, solved = [], 0
    for i, q in enumerate(queries):
        res = sift_frame(q, i, extractor, config.solver_options, config.seed, load_image)
        results.append(res)
        solved += res.record.ok
        done(solved)
    info = {
        "workdir": str(Path(workdir).resolve()),
        "map_points": sift_map.num_points,
        "map_descriptors": len(sift_map.descriptors_MD),
        "ratio": sb.DEFAULT_RATIO,
        "pnp": "pycolmap LO-RANSAC + refinement, native pixels",
    }
    return results, info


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


def _side_content(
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
