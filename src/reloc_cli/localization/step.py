"""The per-image step of `reloc localize`: one query image to one ``FrameResult``.

The network path (``localize_batch``): the query's pixels as its K describes them
(undistorted with its map camera, if any), the network (``model.inference``:
resized as the model was trained, every output cell a 2D-3D correspondence in
resized-image pixels, where ``threshold_px`` applies), the solver seeded by
(seed, the query's position), then the photometric refinement of a solved pose
(``localization.photometric``) when a refiner is given. The SIFT path
(``sift_frame``): the baseline of ``localization.sift_baseline`` on the native
image. A frame the solver cannot solve is a failed result with its reason, never
a made-up pose. ``localize.py`` iterates over the queries and writes the files;
``export.points`` runs the same step.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
import torch

from reloc_cli.data.images import load_rgb
from reloc_cli.errors import CheckpointError
from reloc_cli.localization import sift_baseline as sb
from reloc_cli.localization.inputs import QueryImage
from reloc_cli.localization.photometric import PhotometricRefiner
from reloc_cli.localization.pose_file import PoseRecord
from reloc_cli.mapping.camera import undistort_rgb
from reloc_cli.model.inference import InferenceModel, ModelLoader, Prediction
from reloc_cli.solver.base import SolverOptions, solve_pose
from reloc_cli.training.checkpoint import load_inference_model

ImageLoader = Callable[[Path], np.ndarray]
"""Reads an image file as (H, W, 3) uint8 RGB; tests pass stand-ins."""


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


UNREADABLE = "unreadable-image"
"""The reason of a loose query image that cannot be read (the pose file's
``failed:unreadable-image``); the others of the batch are localized."""


def unreadable_result(query: QueryImage, detail: str) -> FrameResult:
    """The failed result of an image that cannot be read (``detail``: why)."""
    record = PoseRecord(query.name, None, 0, 0.0, f"failed:{UNREADABLE}")
    return FrameResult(record, UNREADABLE, detail, 0, (0, 0), 0.0, 0.0)


def default_model_loader(path: Path, device: torch.device) -> InferenceModel:
    """``training.checkpoint.load_inference_model``."""
    return load_inference_model(path, device)


def default_image_loader(path: Path) -> np.ndarray:
    """``data.images.load_rgb``."""
    return load_rgb(path)


def require_model(path: Path | None) -> Path:
    """``path`` if it exists, else CheckpointError("model not found ...")."""
    if path is None or not Path(path).exists():
        raise CheckpointError("model not found (expected a run folder or a checkpoint file)", path)
    return Path(path)


def load_model(
    path: Path, device: torch.device, loader: ModelLoader | None = None
) -> InferenceModel:
    """The trained network of a run folder or checkpoint, for prediction.

    loader: reads the model (default ``default_model_loader``)."""
    return (loader or default_model_loader)(require_model(path), device)


def query_rgb(query: QueryImage, load_image: ImageLoader) -> np.ndarray:
    """A query's pixels as its K describes them (undistorted with its map camera, if any)."""
    rgb = load_image(query.path)
    if query.camera is None:
        return rgb
    return undistort_rgb(query.camera, rgb)


def solve_prediction(
    query: QueryImage,
    index: int,
    pred: Prediction,
    solver: str,
    options: SolverOptions,
    seed: int,
) -> FrameResult:
    """The pose of one prediction; ``index`` (the query's position among all queries)
    seeds the solver with ``seed``, so a pose does not depend on the batching."""
    xyz_N3 = pred.xyz_N3
    rng = np.random.default_rng([seed, index])  # independent of batching
    t0 = time.perf_counter()
    est = solve_pose(pred.xy_N2, xyz_N3, pred.K_net, options, rng, solver)
    solver_ms = (time.perf_counter() - t0) * 1e3
    status = "ok" if est.ok else f"failed:{est.reason}"
    ms = pred.network_ms + solver_ms
    record = PoseRecord(query.name, est.cam_from_world, est.num_inliers, ms, status)
    valid = int(np.isfinite(xyz_N3).all(axis=1).sum())
    return FrameResult(
        record,
        est.reason,
        est.detail,
        valid,
        pred.size,
        pred.network_ms,
        solver_ms,
        est.inlier_mask,
    )


def refine_result(
    res: FrameResult, refiner: PhotometricRefiner, rgb: np.ndarray, K_native: np.ndarray
) -> FrameResult:
    """A solved frame's pose aligned photometrically to nearby training frames (the
    inliers stay those of the solver's pose)."""
    t0 = time.perf_counter()
    out = refiner.refine_frame_image(rgb, K_native, res.record.cam_from_world)
    ms = (time.perf_counter() - t0) * 1e3
    record = replace(res.record, cam_from_world=out.cam_from_world, ms=res.record.ms + ms)
    return replace(
        res, record=record, refine="refined" if out.refined else out.reason, refine_ms=ms
    )


def localize_batch(
    model: InferenceModel,
    queries: Sequence[QueryImage],
    indices: Sequence[int],
    load_image: ImageLoader,
    *,
    solver: str,
    options: SolverOptions,
    seed: int,
    refiner: PhotometricRefiner | None = None,
) -> Iterator[tuple[Prediction, FrameResult]]:
    """Queries of one network input size, in one forward, each then solved (and
    refined): (prediction, result) per query, in order. ``indices``: their positions
    among all queries (the solver's seeds)."""
    rgbs = [query_rgb(q, load_image) for q in queries]
    preds = model.predict_batch(rgbs, [q.K for q in queries])
    for q, i, rgb, pred in zip(queries, indices, rgbs, preds, strict=True):
        res = solve_prediction(q, i, pred, solver, options, seed)
        if refiner is not None and res.record.ok:
            res = refine_result(res, refiner, rgb, q.K)
        yield pred, res


def sift_frame(
    query: QueryImage,
    index: int,
    extractor: sb.SiftExtractor,
    options: SolverOptions,
    seed: int,
    load_image: ImageLoader,
) -> FrameResult:
    """One query through the SIFT baseline (native pixels), seeded as the network path."""
    t0 = time.perf_counter()
    gray = cv2.cvtColor(query_rgb(query, load_image), cv2.COLOR_RGB2GRAY)
    rng = np.random.default_rng([seed, index])
    est, matches = sb.localize_sift(gray, query.K, extractor, options, rng)
    ms = (time.perf_counter() - t0) * 1e3
    status = "ok" if est.ok else f"failed:{est.reason}"
    record = PoseRecord(query.name, est.cam_from_world, est.num_inliers, ms, status)
    size = (query.width, query.height)
    return FrameResult(record, est.reason, est.detail, matches, size, 0.0, ms)
