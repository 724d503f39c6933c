"""pycolmap's LO-RANSAC absolute pose with non-linear refinement (``--solver pycolmap``).

pycolmap 4.x: ``estimate_and_refine_absolute_pose(points2D, points3D, camera,
estimation_options, refinement_options)`` returns a dict (or None) whose
``cam_from_world`` is a ``Rigid3d`` (rotation quaternion stored x, y, z, w; we only
read ``matrix()``, a 3x4 world -> camera). A PINHOLE camera has no skew: with a
skewed K the pixels are first mapped to the skew-free K (same rays).
"""

from __future__ import annotations

import numpy as np
import pycolmap

from reloc_cli.solver.base import PoseEstimate, SolverOptions, accept_external_pose, failed


def _camera(K_33: np.ndarray, xy_N2: np.ndarray):
    fx, fy, cx, cy = K_33[0, 0], K_33[1, 1], K_33[0, 2], K_33[1, 2]
    # Width and height only bound the image; take them generously from K and the points.
    width = int(np.ceil(max(2 * cx + 1, xy_N2[:, 0].max() + 1, 1)))
    height = int(np.ceil(max(2 * cy + 1, xy_N2[:, 1].max() + 1, 1)))
    return pycolmap.Camera(model="PINHOLE", width=width, height=height, params=[fx, fy, cx, cy])


def solve(
    xy_N2: np.ndarray, xyz_N3: np.ndarray, K_33: np.ndarray, options: SolverOptions, rng
) -> PoseEstimate:
    N = len(xy_N2)
    xy = xy_N2
    if K_33[0, 1] != 0.0:  # remove skew: u' = u - s * y_normalised
        y_norm = (xy_N2[:, 1] - K_33[1, 2]) / K_33[1, 1]
        xy = xy_N2 - np.outer(K_33[0, 1] * y_norm, [1.0, 0.0])
    est = pycolmap.AbsolutePoseEstimationOptions()
    est.ransac.max_error = float(options.threshold_px)
    est.ransac.max_num_trials = int(options.hypotheses)
    est.ransac.min_num_trials = min(int(est.ransac.min_num_trials), int(options.hypotheses))
    est.ransac.confidence = float(options.confidence)
    est.ransac.random_seed = int(rng.integers(0, 2**31 - 1))
    est.ransac.num_threads = 1
    refine = pycolmap.AbsolutePoseRefinementOptions()
    try:
        result = pycolmap.estimate_and_refine_absolute_pose(
            np.ascontiguousarray(xy, np.float64),
            np.ascontiguousarray(xyz_N3, np.float64),
            _camera(K_33, xy),
            est,
            refine,
        )
    except (RuntimeError, ValueError) as exc:
        return failed(N, "pycolmap-error", str(exc).strip().splitlines()[0] if str(exc) else "")
    if result is None:
        return failed(N, "no-valid-hypothesis", "pycolmap found no pose")
    cam_from_world = np.eye(4)
    cam_from_world[:3, :] = np.asarray(result["cam_from_world"].matrix(), dtype=np.float64)
    return accept_external_pose(cam_from_world, xy_N2, xyz_N3, K_33, options, "pycolmap")
