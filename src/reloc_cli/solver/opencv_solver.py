"""OpenCV's solvePnPRansac with USAC (for comparison behind ``--solver opencv``).

USAC's maximum iterations, threshold, confidence and random state come from
SolverOptions and the rng. The returned inlier mask is recomputed with our own
reprojection test, so that every solver counts inliers the same way.
"""

from __future__ import annotations

import cv2
import numpy as np

from reloc_cli.solver.base import PoseEstimate, SolverOptions, accept_external_pose, failed


def usac_params(options: SolverOptions, rng: np.random.Generator) -> cv2.UsacParams:
    params = cv2.UsacParams()
    params.maxIterations = int(options.hypotheses)
    params.threshold = float(options.threshold_px)
    params.confidence = float(options.confidence)
    params.randomGeneratorState = int(rng.integers(0, 2**31 - 1))
    params.isParallel = False
    return params


def solve(
    xy_N2: np.ndarray, xyz_N3: np.ndarray, K_33: np.ndarray, options: SolverOptions, rng
) -> PoseEstimate:
    N = len(xy_N2)
    try:
        # The UsacParams overload returns (retval, cameraMatrix, rvec, tvec, inliers).
        ok, _, rvec, tvec, _ = cv2.solvePnPRansac(
            np.ascontiguousarray(xyz_N3, np.float64),
            np.ascontiguousarray(xy_N2, np.float64),
            K_33,
            None,
            params=usac_params(options, rng),
        )
    except cv2.error as exc:
        first = str(exc).strip().splitlines()[-1] if str(exc).strip() else "cv2.error"
        return failed(N, "opencv-error", first)
    if not ok or rvec is None or tvec is None or not np.all(np.isfinite(rvec)):
        return failed(N, "no-valid-hypothesis", "cv2.solvePnPRansac found no pose")
    cam_from_world = np.eye(4)
    cam_from_world[:3, :3] = cv2.Rodrigues(rvec)[0]
    cam_from_world[:3, 3] = tvec.reshape(3)
    return accept_external_pose(cam_from_world, xy_N2, xyz_N3, K_33, options, "cv2.solvePnPRansac")
