"""`reloc localize` as a library: images -> network -> RANSAC -> pose file + JSON side file.

This module is the driver: it checks the inputs and outputs, batches the queries
by network input size, runs each through the per-image step
(``localization.step``: network, solver, photometric refinement; or the SIFT
baseline), and writes the pose file and its JSON side file. A loose image that
cannot be read costs only itself: it is written as ``failed:unreadable-image``.
How an image meets the network (resizing, K, output cells) is ``model.inference``'s.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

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
    UNREADABLE,
    FrameResult,
    ImageLoader,
    default_image_loader,
    default_model_loader,
    localize_batch,
    require_model,
    sift_frame,
    unreadable_result,
)
from reloc_cli.localization.summary import LocalizeSummary, side_content
from reloc_cli.model.inference import InferenceModel, ModelLoader
from reloc_cli.progress import SILENT, ProgressSink, running
from reloc_cli.scene.io import load_scene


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


def _batches(
    queries: list[QueryImage], indices: list[int], image_height: int, batch_size: int
) -> Iterator[list[int]]:
    """Of ``indices`` into ``queries``, runs of consecutive ones sharing one network
    input size, batch_size at most."""
    batch: list[int] = []
    size = None
    for i in indices:
        q = queries[i]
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
    if queries and all(q.problem for q in queries):  # before the model is loaded
        raise InputError(_none_readable(len(queries), queries[0].problem), queries[0].path)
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
    side = side_content(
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
    readable = []
    for i, q in enumerate(queries):
        if q.problem:  # a loose image whose header is unreadable: failed, the rest go on
            results[i] = unreadable_result(q, q.problem)
            done(solved)
        else:
            readable.append(i)
    for batch in _batches(queries, readable, model.image_height, config.batch_size):
        # loose images: one that cannot be decoded (truncated) is failed, the rest go on;
        # a prepared scene's frame that cannot be is an error (the scene is damaged)
        pixels: dict[Path, np.ndarray] = {}
        for i in batch:
            try:
                pixels[queries[i].path] = load_image(queries[i].path)
            except InputError as exc:
                if config.scene is not None:
                    raise
                results[i] = unreadable_result(queries[i], exc.message)
                done(solved)
        batch = [i for i in batch if queries[i].path in pixels]
        if not batch:
            continue
        steps = localize_batch(
            model,
            [queries[i] for i in batch],
            batch,
            pixels.__getitem__,
            solver=config.solver,
            options=config.solver_options,
            seed=config.seed,
            refiner=refiner,
        )
        for i, (_, res) in zip(batch, steps, strict=True):
            results[i] = res
            solved += res.record.ok
            done(solved)
    frames = [r for r in results if r is not None]
    if frames and all(f.reason == UNREADABLE for f in frames):
        raise InputError(_none_readable(len(frames), frames[0].detail), queries[0].path)
    return frames


def _none_readable(n: int, detail: str) -> str:
    return f"none of the {n} images can be read: {detail}" if n > 1 else detail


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
    workdir = sb.workdir_of(scene.provenance, config.workdir, Path(config.scene))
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
