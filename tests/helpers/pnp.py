"""Synthetic 2D-3D correspondences with known pose and known outliers (tests, benchmarks).

Inliers: pixels drawn uniformly over the image, depths uniform in a range, lifted to
world points with the true pose; optional Gaussian pixel noise. Outliers: their
pixel is redrawn uniformly over the image, at least ``outlier_margin_px`` from the
true projection, so that under any threshold below that margin they are outliers
of the true pose and the true inlier set is known exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reloc_cli.geometry import invert_rigid, quat_wxyz_to_matrix, rigid, transform_points, unproject


@dataclass(frozen=True)
class Correspondences:
    xy_N2: np.ndarray
    xyz_N3: np.ndarray
    K_33: np.ndarray
    cam_from_world: np.ndarray
    inlier_mask: np.ndarray  # (N,) True where the correspondence is an inlier
    width: int
    height: int


DEFAULT_K = np.array([[520.0, 0.0, 300.0], [0.0, 545.0, 262.0], [0.0, 0.0, 1.0]])
"""fx != fy and a principal point off the image centre (640 x 480)."""


def random_cam_from_world(rng: np.random.Generator, scale: float = 2.0) -> np.ndarray:
    return rigid(quat_wxyz_to_matrix(rng.normal(size=4)), rng.normal(scale=scale, size=3))


def make_correspondences(
    rng: np.random.Generator,
    num_points: int = 4800,
    outlier_ratio: float = 0.5,
    noise_px: float = 0.0,
    K_33: np.ndarray = DEFAULT_K,
    width: int = 640,
    height: int = 480,
    depth_range: tuple[float, float] = (1.0, 6.0),
    outlier_margin_px: float = 30.0,
) -> Correspondences:
    cam_from_world = random_cam_from_world(rng)
    size = np.array([width, height], dtype=np.float64)
    uv = rng.uniform(-0.5, size - 0.5, size=(num_points, 2))
    depth = rng.uniform(*depth_range, size=num_points)
    xyz = transform_points(invert_rigid(cam_from_world), unproject(K_33, uv, depth))
    xy = uv + rng.normal(scale=noise_px, size=uv.shape) if noise_px > 0 else uv.copy()
    n_out = round(outlier_ratio * num_points)
    out_idx = rng.permutation(num_points)[:n_out]
    todo = out_idx
    while len(todo):
        xy[todo] = rng.uniform(-0.5, size - 0.5, size=(len(todo), 2))
        todo = todo[np.linalg.norm(xy[todo] - uv[todo], axis=1) < outlier_margin_px]
    inliers = np.ones(num_points, bool)
    inliers[out_idx] = False
    return Correspondences(xy, xyz, np.asarray(K_33, float), cam_from_world, inliers, width, height)
