"""Scene-coordinate error of a trained network against depth (measurement only).

Training never sees depth; this module uses a dataset's depth maps (the synthetic
scenes' exact ones) to measure how far the predicted scene coordinates are from
the true surface points, for benchmarks and the results docs.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from reloc_cli.data.frame import Frame
from reloc_cli.data.images import load_depth_m, load_frame_rgb
from reloc_cli.geometry import transform_points, unproject
from reloc_cli.grid import cell_centres_pixels_np
from reloc_cli.model.inference import InferenceModel


def true_cell_coordinates(frame: Frame, out_h: int, out_w: int, K_net_33: np.ndarray) -> np.ndarray:
    """(out_h * out_w, 3) world points seen at each output cell's pixel; NaN without depth.

    The cell pixel lives in the resized network input; it maps back to the native
    image as u_native = (u + 0.5) / s - 0.5 (the integer-pixel-centre convention).
    """
    if frame.depth_path is None or not frame.depth_registered:
        raise ValueError(f"frame {frame.name} has no depth registered to its colour image")
    depth_HW = load_depth_m(frame)
    uv_net = cell_centres_pixels_np(out_h, out_w)
    sx = K_net_33[0, 0] / frame.K[0, 0]
    sy = K_net_33[1, 1] / frame.K[1, 1]
    uv_native = np.stack([(uv_net[:, 0] + 0.5) / sx - 0.5, (uv_net[:, 1] + 0.5) / sy - 0.5], 1)
    cols = np.clip(np.rint(uv_native[:, 0]).astype(int), 0, depth_HW.shape[1] - 1)
    rows = np.clip(np.rint(uv_native[:, 1]).astype(int), 0, depth_HW.shape[0] - 1)
    z = depth_HW[rows, cols].astype(np.float64)
    points_cam = unproject(frame.K, uv_native, z)
    points_world = transform_points(frame.world_from_cam, points_cam)
    points_world[z <= 0] = np.nan
    return points_world


def scene_coordinate_errors(
    model: InferenceModel, frames: list[Frame], device: torch.device | None = None
) -> np.ndarray:
    """Per-frame median distance (metres) between predicted and true scene coordinates.

    device: where the network input goes (default: the model's)."""
    if device is not None:
        model = replace(model, device=torch.device(device))
    medians = []
    for frame in frames:
        pred = model.predict(load_frame_rgb(frame), frame.K)
        _, h, w = pred.world_3hw.shape
        truth = true_cell_coordinates(frame, h, w, pred.K_net)
        err = np.linalg.norm(pred.xyz_N3 - truth, axis=1)
        medians.append(float(np.nanmedian(err)))
    return np.asarray(medians)
