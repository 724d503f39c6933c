"""`reloc localize` as a library: images -> network -> RANSAC -> pose file + JSON side file.

Each image is resized as the model was trained (height = the model's
image_height, width from the aspect rounded to a multiple of 8, area
interpolation) and K is scaled alike (``geometry.scale_intrinsics``). Output cell
(r, c) of the network is the pixel (8c + 3.5, 8r + 3.5) of that resized image
(docs/conventions.md), so the solver works in resized-image pixels, where
``threshold_px`` applies. A frame the solver cannot solve is written as failed
with its reason, never with a made-up pose.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from reloc_cli import __version__
from reloc_cli.atomic import write_text_atomic
from reloc_cli.errors import CheckpointError, ConfigError, InputError
from reloc_cli.geometry import scale_intrinsics
from reloc_cli.grid import cell_centres_pixels_np, grid_shape, input_size
from reloc_cli.localization.inputs import QueryImage, loose_images, scene_images
from reloc_cli.localization.output_checks import check_pose_outputs
from reloc_cli.localization.photometric import PhotometricRefiner
from reloc_cli.localization.pose_file import PoseRecord, write_pose_file
from reloc_cli.progress import SILENT, ProgressSink, running
from reloc_cli.solver.base import SOLVERS, SolverOptions, solve_pose

if TYPE_CHECKING:
    import torch

    from reloc_cli.training.checkpoint import InferenceModel

SIDE_FORMAT = "reloc-localize"
SIDE_VERSION = 1


@dataclass(frozen=True)
class LocalizeConfig:
    """Everything `reloc localize` needs.

    images: files, folders or globs of loose images (with ``focal``,
        ``intrinsics`` = (fx, fy, cx, cy) or ``camera``: a `reloc map` dataset whose
        camera took them, so they are undistorted); or ``scene`` + ``split``, not both.
    out: the pose file; the side file is ``<out>.json`` (e.g. poses.txt.json).
    batch_size: images per network forward (images of one input size only).
    every: with ``scene``, localize every k-th frame of the split only (quick checks).
    method: ``network`` (the learned localizer, ``model``), or ``sift``: the classical
        SIFT + PnP baseline over `prepare`'s COLMAP work folder (``workdir``, default
        the one the scene recorded; ``localization.sift_baseline``), no model needed.
    photometric: refine each network pose by aligning the image to nearby training
        frames (``localization.photometric``; not in the paper) when ``references``
        (default: ``scene``) is a scene file with dense depth (``prepare --dense``).
    references: the prepared scene whose training frames refine the poses of loose
        images (default: ``scene``).
    """

    model: Path | None
    out: Path
    images: tuple[str, ...] = ()
    scene: Path | None = None
    split: str = "test"
    focal: float | None = None
    intrinsics: tuple[float, float, float, float] | None = None
    camera: Path | None = None
    solver: str = "ours"
    solver_options: SolverOptions = field(default_factory=SolverOptions)
    device: str = "auto"
    seed: int = 0
    batch_size: int = 1
    overwrite: bool = False
    every: int = 1
    method: str = "network"
    workdir: Path | None = None
    photometric: bool = True
    references: Path | None = None


@dataclass(frozen=True)
class FrameResult:
    """One image's outcome; ``record`` is what the pose file holds."""

    record: PoseRecord
    reason: str
    detail: str
    valid_points: int
    input_size: tuple[int, int]  # (width, height) of the network input
    network_ms: float
    solver_ms: float
    inlier_mask: np.ndarray | None = field(default=None, repr=False, compare=False)
    """(h * w,) bool over the output cells, row-major: the final pose's inliers."""
    refine: str = ""  # "refined", or why the photometric refinement kept RANSAC's pose
    refine_ms: float = 0.0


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


def side_file_path(out: Path) -> Path:
    """``poses.txt`` -> ``poses.txt.json`` (what `reloc report` looks for)."""
    out = Path(out)
    return out.with_name(out.name + ".json")


ModelLoader = Callable[[Path, "torch.device"], "InferenceModel"]
"""Reads a run folder or checkpoint into a model on a device; tests pass stand-ins."""
ImageLoader = Callable[[Path], np.ndarray]
"""Reads an image file as (H, W, 3) uint8 RGB; tests pass stand-ins."""


def default_model_loader(path: Path, device: torch.device) -> InferenceModel:
    """``training.checkpoint.load_inference_model``, imported (with torch) only when called."""
    from reloc_cli.training.checkpoint import load_inference_model

    return load_inference_model(path, device)


def default_image_loader(path: Path) -> np.ndarray:
    """``data.images.load_rgb``."""
    from reloc_cli.data.images import load_rgb

    return load_rgb(path)


def _query_rgb(query: QueryImage, load_image: ImageLoader) -> np.ndarray:
    """A query's pixels as its K describes them (undistorted with its map camera, if any)."""
    rgb = load_image(query.path)
    if query.camera is None:
        return rgb
    from reloc_cli.mapping.camera import undistort_rgb

    return undistort_rgb(query.camera, rgb)


def prepare_image(
    rgb_HW3: np.ndarray, K_33: np.ndarray, image_height: int
) -> tuple[np.ndarray, np.ndarray]:
    """Resize to the network input (area interpolation) and scale K alike."""
    H, W = rgb_HW3.shape[:2]
    w, h = input_size(W, H, image_height)
    if (w, h) != (W, H):
        rgb_HW3 = cv2.resize(rgb_HW3, (w, h), interpolation=cv2.INTER_AREA)
    return rgb_HW3, scale_intrinsics(K_33, w / W, h / H)


def _queries(config: LocalizeConfig) -> tuple[list[QueryImage], str | None]:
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
    return loose_images(config.images, config.focal, config.intrinsics, config.camera), None


METHODS = ("network", "sift")


def _check_config(config: LocalizeConfig) -> None:
    if config.method not in METHODS:
        raise ConfigError(f"unknown method {config.method!r}; choose one of {', '.join(METHODS)}")
    if config.method == "network" and config.model is None:
        raise ConfigError("--model is required (a run folder or checkpoint of `reloc train`)")
    if config.method == "sift" and config.scene is None:
        raise ConfigError("--method sift localizes the frames of a prepared scene: pass --scene")
    if config.solver not in SOLVERS:
        raise ConfigError(f"unknown solver {config.solver!r}; choose one of {', '.join(SOLVERS)}")
    if config.every < 1:
        raise ConfigError(f"every must be at least 1, got {config.every}")
    if config.batch_size < 1:
        raise ConfigError(f"--batch-size must be at least 1, got {config.batch_size}")
    if Path(config.out).is_dir():
        raise ConfigError(f"--out {config.out} is a folder; give a pose file name")
    for path in (Path(config.out), side_file_path(config.out)):
        if path.exists() and not config.overwrite:
            raise ConfigError(f"{path} exists; pass --overwrite to replace it")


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


def _forward(model: InferenceModel, images: list[np.ndarray], device) -> tuple[np.ndarray, float]:
    """(B, 3, h, w) float64 world coordinates, and the forward time in ms."""
    import torch

    batch = torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).to(device)
    batch = batch.float().div_(255.0).contiguous(memory_format=torch.channels_last)
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    t0 = time.perf_counter()
    with torch.inference_mode():
        pred = model.net(batch)
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    ms = (time.perf_counter() - t0) * 1e3
    H, W = images[0].shape[:2]
    expected = (len(images), 3, *grid_shape(W, H))
    if tuple(pred.shape) != expected:
        raise RuntimeError(f"network returned {tuple(pred.shape)}, expected {expected}")
    return pred.double().cpu().numpy(), ms


def _solve_one(
    q: QueryImage,
    index: int,
    pred_3hw: np.ndarray,
    K_net: np.ndarray,
    size: tuple[int, int],
    network_ms: float,
    config: LocalizeConfig,
) -> FrameResult:
    xyz_N3 = pred_3hw.reshape(3, -1).T
    xy_N2 = cell_centres_pixels_np(*pred_3hw.shape[1:])
    rng = np.random.default_rng([config.seed, index])  # independent of batching
    t0 = time.perf_counter()
    est = solve_pose(xy_N2, xyz_N3, K_net, config.solver_options, rng, config.solver)
    solver_ms = (time.perf_counter() - t0) * 1e3
    status = "ok" if est.ok else f"failed:{est.reason}"
    record = PoseRecord(q.name, est.cam_from_world, est.num_inliers, network_ms + solver_ms, status)
    valid = int(np.isfinite(xyz_N3).all(axis=1).sum())
    return FrameResult(
        record, est.reason, est.detail, valid, size, network_ms, solver_ms, est.inlier_mask
    )


@dataclass(frozen=True)
class Prediction:
    """One query through the network and the solver, as ``localize`` does it.

    image_hw3: the network input (uint8 RGB, resized); K_net: its intrinsics;
    world_3hw: float64 world coordinates per output cell; result: the solved frame.
    """

    image_hw3: np.ndarray
    K_net: np.ndarray
    world_3hw: np.ndarray
    result: FrameResult


def load_model(
    path: Path, device: torch.device, loader: ModelLoader | None = None
) -> InferenceModel:
    """The trained network of a run folder or checkpoint, for prediction.

    loader: reads the model (default ``default_model_loader``)."""
    if not Path(path).exists():
        raise CheckpointError("model not found (expected a run folder or a checkpoint file)", path)
    return (loader or default_model_loader)(Path(path), device)


def predict_one(
    model: InferenceModel,
    query: QueryImage,
    index: int,
    config: LocalizeConfig,
    device,
    image_loader: ImageLoader | None = None,
) -> Prediction:
    """Predict and solve one query; ``index`` (its position among the split's queries)
    seeds the solver as in ``localize``, so the pose equals the pose file's.

    image_loader: reads the query image (default ``default_image_loader``)."""
    rgb = (image_loader or default_image_loader)(query.path)
    img, K_net = prepare_image(rgb, query.K, model.image_height)
    pred, ms = _forward(model, [img], device)
    size = (img.shape[1], img.shape[0])
    return Prediction(
        img, K_net, pred[0], _solve_one(query, index, pred[0], K_net, size, ms, config)
    )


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
    from reloc_cli.devices import resolve_device

    load_image = image_loader or default_image_loader

    _check_config(config)
    queries, scene_name = _queries(config)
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
            if config.model is None or not Path(config.model).exists():
                raise CheckpointError(
                    "model not found (expected a run folder or a checkpoint file)", config.model
                )
            device = resolve_device(config.device)
            model = (model_loader or default_model_loader)(Path(config.model), device)
            frames = _localize_network(config, queries, model, device, done, load_image)
            method_info = {}
    summary = LocalizeSummary(Path(config.out), side_file_path(config.out), frames)
    total_s = time.perf_counter() - t_start
    write_pose_file(summary.out, [f.record for f in frames])
    side = _side_content(config, model, scene_name, summary, total_s, device, method_info)
    write_text_atomic(summary.side_file, json.dumps(side, indent=2, allow_nan=False) + "\n")
    return summary


def _localize_network(
    config: LocalizeConfig,
    queries: list[QueryImage],
    model: InferenceModel,
    device,
    done,
    load_image: ImageLoader,
) -> list[FrameResult]:
    results: list[FrameResult | None] = [None] * len(queries)
    solved = 0
    refiner = photometric_refiner(config)
    for batch in _batches(queries, model.image_height, config.batch_size):
        rgbs = [_query_rgb(queries[i], load_image) for i in batch]
        prepared = [
            prepare_image(rgb, queries[i].K, model.image_height)
            for rgb, i in zip(rgbs, batch, strict=True)
        ]
        pred, ms = _forward(model, [img for img, _ in prepared], device)
        for j, i in enumerate(batch):
            img, K_net = prepared[j]
            size = (img.shape[1], img.shape[0])
            res = _solve_one(queries[i], i, pred[j], K_net, size, ms / len(batch), config)
            if refiner is not None and res.record.ok:
                res = _refined(res, refiner, rgbs[j], queries[i].K)
            results[i] = res
            solved += res.record.ok
            done(solved)
    return [r for r in results if r is not None]


def photometric_refiner(config: LocalizeConfig) -> PhotometricRefiner | None:
    """The refiner over ``config.references`` (or ``config.scene``), or None when off
    or when that scene has no dense depth; an explicit ``references`` without dense
    depth is an error."""
    from reloc_cli.scene.io import load_scene

    path = config.references if config.references is not None else config.scene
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


def _refined(
    res: FrameResult, refiner: PhotometricRefiner, rgb: np.ndarray, K_native: np.ndarray
) -> FrameResult:
    t0 = time.perf_counter()
    out = refiner.refine_frame_image(rgb, K_native, res.record.cam_from_world)
    ms = (time.perf_counter() - t0) * 1e3
    record = replace(res.record, cam_from_world=out.cam_from_world, ms=res.record.ms + ms)
    return replace(
        res, record=record, refine="refined" if out.refined else out.reason, refine_ms=ms
    )


def _localize_sift(
    config: LocalizeConfig, queries: list[QueryImage], done, load_image: ImageLoader
) -> tuple[list[FrameResult], dict[str, Any]]:
    from reloc_cli.localization import sift_baseline as sb
    from reloc_cli.scene.io import load_scene

    if config.scene is None:  # _check_config refuses this first
        raise ConfigError("--method sift localizes the frames of a prepared scene: pass --scene")
    scene = load_scene(config.scene)
    workdir = sb.workdir_of(scene.provenance, config.workdir)
    colmap_options = scene.provenance.get("options", {}).get("colmap", {})
    sift_map = sb.load_sift_map(workdir, colmap_options)
    extractor = sb.SiftExtractor(sift_map)
    results, solved = [], 0
    for i, q in enumerate(queries):
        t0 = time.perf_counter()
        gray = cv2.cvtColor(_query_rgb(q, load_image), cv2.COLOR_RGB2GRAY)
        rng = np.random.default_rng([config.seed, i])
        est, matches = sb.localize_sift(gray, q.K, extractor, config.solver_options, rng)
        ms = (time.perf_counter() - t0) * 1e3
        status = "ok" if est.ok else f"failed:{est.reason}"
        record = PoseRecord(q.name, est.cam_from_world, est.num_inliers, ms, status)
        results.append(
            FrameResult(record, est.reason, est.detail, matches, (q.width, q.height), 0.0, ms)
        )
        solved += record.ok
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
    from reloc_cli.training.config import TrainConfig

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


def _intrinsics_meta(config: LocalizeConfig) -> Any:
    if config.scene is not None:
        return "scene"
    if config.camera is not None:
        return {"camera": str(Path(config.camera).resolve())}
    return {"focal": config.focal} if config.focal is not None else {"K": config.intrinsics}


def _photometric_meta(config: LocalizeConfig, summary: LocalizeSummary) -> dict[str, Any] | None:
    tried = [f for f in summary.frames if f.refine]
    if config.method != "network" or not tried:
        return None
    path = config.references if config.references is not None else config.scene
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
        "intrinsics": _intrinsics_meta(config),
        "solver": config.solver,
        "solver_options": config.solver_options.to_dict(),
        "photometric": _photometric_meta(config, summary),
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
