"""The comparison solvers (OpenCV USAC, pycolmap) behind the same interface."""

from __future__ import annotations

import numpy as np
import pytest

from helpers.pnp import make_correspondences
from reloc_cli.geometry import pose_errors
from reloc_cli.solver import SolverOptions, solve_pose

N = 4800
# Noise-free: every solver ends with a refinement on the inliers, so the pose is
# exact up to its convergence tolerance (OpenCV's USAC polisher stops earliest).
# With 1 px noise, USAC's polisher (a few iterations) leaves more error than a full
# least-squares fit: measured up to 15 mm / 0.3 deg at 80 % outliers.
TOLERANCE = {
    ("opencv", 0.0): (1e-3, 0.01),
    ("opencv", 1.0): (5e-2, 0.5),
    ("pycolmap", 0.0): (1e-3, 0.01),
    ("pycolmap", 1.0): (5e-3, 0.1),
}


@pytest.mark.parametrize("noise_px", [0.0, 1.0])
@pytest.mark.parametrize("outlier_ratio", [0.0, 0.5, 0.8])
@pytest.mark.parametrize("solver", ["opencv", "pycolmap"])
def test_recovers_pose_and_inliers(solver, outlier_ratio, noise_px):
    data = make_correspondences(np.random.default_rng(21), N, outlier_ratio, noise_px=noise_px)
    est = solve_pose(
        data.xy_N2, data.xyz_N3, data.K_33, SolverOptions(), np.random.default_rng(3), solver
    )
    assert est.status == "ok", est.detail
    t_err, r_err = pose_errors(est.cam_from_world, data.cam_from_world)
    t_tol, r_tol = TOLERANCE[(solver, noise_px)]
    assert t_err < t_tol and r_err < r_tol
    np.testing.assert_array_equal(est.inlier_mask, data.inlier_mask)


@pytest.mark.parametrize("solver", ["opencv", "pycolmap"])
def test_deterministic_for_a_seed(solver):
    data = make_correspondences(np.random.default_rng(22), N, 0.5, noise_px=1.0)
    runs = [
        solve_pose(
            data.xy_N2, data.xyz_N3, data.K_33, SolverOptions(), np.random.default_rng(5), solver
        )
        for _ in range(2)
    ]
    np.testing.assert_array_equal(runs[0].cam_from_world, runs[1].cam_from_world)


def test_pycolmap_with_skewed_intrinsics():
    K = np.array([[500.0, 4.0, 310.0], [0.0, 480.0, 200.0], [0.0, 0.0, 1.0]])
    data = make_correspondences(np.random.default_rng(23), 2000, 0.5, K_33=K)
    est = solve_pose(
        data.xy_N2, data.xyz_N3, K, SolverOptions(), np.random.default_rng(0), "pycolmap"
    )
    t_err, r_err = pose_errors(est.cam_from_world, data.cam_from_world)
    assert t_err < 1e-3 and r_err < 0.01
    np.testing.assert_array_equal(est.inlier_mask, data.inlier_mask)
