"""Predicted scene coordinates of chosen frames, with colours and the final pose's inliers.

Each frame goes through ``reloc localize``'s per-image step
(``localization.step.localize_batch``): the same model loading, resizing and
network (``model.inference``) and solver (seeded by the frame's position in its
split), so a frame's inliers are those of the pose that ``localize`` writes for
it. The photometric refinement is left out: it moves a pose, not its inliers. Output cell (r, c) stands for the 8x8 block of the
network input at pixels (8c .. 8c + 7, 8r .. 8r + 7); its colour is that block's
mean RGB.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from reloc_cli.devices import resolve_device
from reloc_cli.errors import ConfigError
from reloc_cli.grid import OUTPUT_STRIDE as STRIDE
from reloc_cli.localization.inputs import scene_images
from reloc_cli.localization.step import (
    ImageLoader,
    default_image_loader,
    load_model,
    localize_batch,
)
from reloc_cli.model.inference import ModelLoader
from reloc_cli.progress import SILENT, ProgressSink
from reloc_cli.solver.base import SolverOptions


@dataclass(frozen=True)
class FramePoints:
    """One frame's predictions: N = h * w output cells, row-major.

    xyz_N3: float64 world coordinates (metres; NaN where the network gave none);
    rgb_N3: uint8 mean colour of each cell's 8x8 block; inlier_N: the final pose's
    inliers (all False when the frame failed); cam_from_world: the solver's pose
    (``localize`` may refine it photometrically), None when it failed.
    """

    name: str
    xyz_N3: np.ndarray
    rgb_N3: np.ndarray
    inlier_N: np.ndarray
    cam_from_world: np.ndarray | None
    status: str


def select_frames(
    names: Sequence[str], chosen: Sequence[str] | None = None, every: int = 1
) -> list[int]:
    """Indices into ``names``: the ``chosen`` names (in the split's order; an unknown
    name is a ConfigError), else every ``every``-th frame."""
    if every < 1:
        raise ConfigError(f"--every must be at least 1, got {every}")
    if chosen:
        known = set(names)
        unknown = [n for n in chosen if n not in known]
        if unknown:
            more = f" ({len(unknown) - 1} more)" if len(unknown) > 1 else ""
            raise ConfigError(f"frame {unknown[0]!r} is not in the split{more}")
        wanted = set(chosen)
        return [i for i, n in enumerate(names) if n in wanted]
    return list(range(0, len(names), every))


def block_colours(image_hw3: np.ndarray, out_h: int, out_w: int) -> np.ndarray:
    """(out_h * out_w, 3) uint8: the mean colour of each output cell's 8x8 block."""
    H, W = image_hw3.shape[:2]
    if (out_h * STRIDE, out_w * STRIDE) != (H, W):
        raise ValueError(f"image {W}x{H} does not match {out_w}x{out_h} cells of {STRIDE} px")
    small = cv2.resize(image_hw3, (out_w, out_h), interpolation=cv2.INTER_AREA)
    return small.reshape(-1, 3).astype(np.uint8)


def predict_scene_points(
    model: Path,
    scene: Path,
    split: str = "test",
    *,
    frames: Sequence[str] | None = None,
    every: int = 1,
    device: str = "auto",
    solver: str = "ours",
    solver_options: SolverOptions | None = None,
    seed: int = 0,
    progress: ProgressSink = SILENT,
    model_loader: ModelLoader | None = None,
    image_loader: ImageLoader | None = None,
) -> list[FramePoints]:
    """Predictions for the chosen frames of one split of a scene file.

    solver, solver_options, seed: as given to ``reloc localize`` (its defaults here),
    so that the inliers are those of the poses it wrote.
    progress: task ``predict``, one unit a frame.
    model_loader, image_loader: as given to ``localize`` (None: its defaults).
    """
    queries, _ = scene_images(Path(scene), split)
    indices = select_frames([q.name for q in queries], frames, every)
    torch_device = resolve_device(device)
    net = load_model(Path(model), torch_device, model_loader)
    load_image = image_loader or default_image_loader
    options = solver_options or SolverOptions()
    out = []
    progress.start("predict", len(indices))
    for i in indices:
        ((pred, res),) = localize_batch(
            net, [queries[i]], [i], load_image, solver=solver, options=options, seed=seed
        )
        _, h, w = pred.world_3hw.shape
        xyz = pred.xyz_N3.copy()
        mask = res.inlier_mask
        inliers = np.zeros(h * w, bool) if mask is None else np.asarray(mask, bool).copy()
        rec = res.record
        out.append(
            FramePoints(
                name=queries[i].name,
                xyz_N3=xyz,
                rgb_N3=block_colours(pred.image_hw3, h, w),
                inlier_N=inliers,
                cam_from_world=rec.cam_from_world,
                status=rec.status,
            )
        )
        progress.update("predict", advance=1)
    progress.end("predict")
    return out


def stack_points(
    frames: Sequence[FramePoints], inliers_only: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """All frames' points (M, 3) float64 and colours (M, 3) uint8, finite points only;
    ``inliers_only`` keeps the final poses' inliers (the confidence filter)."""
    xyz, rgb = [], []
    for f in frames:
        keep = np.isfinite(f.xyz_N3).all(axis=1)
        if inliers_only:
            keep &= f.inlier_N
        xyz.append(f.xyz_N3[keep])
        rgb.append(f.rgb_N3[keep])
    if not xyz:
        return np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
    return np.concatenate(xyz), np.concatenate(rgb)
