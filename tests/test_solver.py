"""Our RANSAC (P3P hypotheses from sets of 4, vectorised inlier counts, LM refinement)."""

from __future__ import annotations

import numpy as np
import pytest

from helpers.pnp import make_correspondences, random_cam_from_world
from reloc_cli.errors import ConfigError
from reloc_cli.geometry import pose_errors, project
from reloc_cli.solver import SOLVERS, SolverOptions, solve_pose
from reloc_cli.solver.ransac import InlierCounter, sets_needed

N = 4800


@pytest.mark.parametrize("outlier_ratio", [0.0, 0.5, 0.8])
def test_exact_correspondences_recover_pose_and_inliers(outlier_ratio):
    data = make_correspondences(np.random.default_rng(11), N, outlier_ratio)
    est = solve_pose(data.xy_N2, data.xyz_N3, data.K_33, SolverOptions(), np.random.default_rng(0))
    assert est.status == "ok", est.detail
    t_err, r_err = pose_errors(est.cam_from_world, data.cam_from_world)
    assert t_err < 1e-3 and r_err < 0.01
    np.testing.assert_array_equal(est.inlier_mask, data.inlier_mask)
    assert est.num_inliers == data.inlier_mask.sum()


@pytest.mark.parametrize("outlier_ratio", [0.0, 0.5, 0.8])
def test_noisy_correspondences_within_tolerance(outlier_ratio):
    # 1 px Gaussian noise over >= 960 inliers at 1-6 m: the pose is good to a few mm
    # (measured <= 0.8 mm, 0.025 deg); tolerances leave room for other seeds.
    data = make_correspondences(np.random.default_rng(12), N, outlier_ratio, noise_px=1.0)
    est = solve_pose(data.xy_N2, data.xyz_N3, data.K_33, SolverOptions(), np.random.default_rng(1))
    assert est.ok
    t_err, r_err = pose_errors(est.cam_from_world, data.cam_from_world)
    assert t_err < 5e-3 and r_err < 0.1
    # Outliers lie >= 30 px from their true projection, inliers within a few px.
    np.testing.assert_array_equal(est.inlier_mask, data.inlier_mask)


def test_paper_mode_without_early_stop():
    data = make_correspondences(np.random.default_rng(13), N, 0.5)
    options = SolverOptions(early_stop=False)
    est = solve_pose(data.xy_N2, data.xyz_N3, data.K_33, options, np.random.default_rng(0))
    assert est.ok
    np.testing.assert_array_equal(est.inlier_mask, data.inlier_mask)


def test_skewed_intrinsics():
    K = np.array([[500.0, 3.0, 310.0], [0.0, 480.0, 200.0], [0.0, 0.0, 1.0]])
    data = make_correspondences(np.random.default_rng(14), 2000, 0.5, K_33=K)
    est = solve_pose(data.xy_N2, data.xyz_N3, K, SolverOptions(), np.random.default_rng(0))
    t_err, r_err = pose_errors(est.cam_from_world, data.cam_from_world)
    assert t_err < 1e-3 and r_err < 0.01
    np.testing.assert_array_equal(est.inlier_mask, data.inlier_mask)


def test_deterministic_for_a_seed():
    data = make_correspondences(np.random.default_rng(15), N, 0.8, noise_px=1.0)
    runs = [
        solve_pose(data.xy_N2, data.xyz_N3, data.K_33, SolverOptions(), np.random.default_rng(7))
        for _ in range(2)
    ]
    np.testing.assert_array_equal(runs[0].cam_from_world, runs[1].cam_from_world)
    np.testing.assert_array_equal(runs[0].inlier_mask, runs[1].inlier_mask)


def test_nan_rows_are_dropped_and_masked_false():
    data = make_correspondences(np.random.default_rng(16), 1000, 0.3)
    xyz = data.xyz_N3.copy()
    xy = data.xy_N2.copy()
    xyz[::7, 1] = np.nan
    xy[3::11, 0] = np.inf
    est = solve_pose(xy, xyz, data.K_33, SolverOptions(), np.random.default_rng(0))
    assert est.ok
    bad = ~np.isfinite(xyz).all(1) | ~np.isfinite(xy).all(1)
    assert not est.inlier_mask[bad].any()
    np.testing.assert_array_equal(est.inlier_mask[~bad], data.inlier_mask[~bad])


def _degenerate_inputs():
    rng = np.random.default_rng(17)
    data = make_correspondences(rng, 500, 0.0)
    xy, xyz = data.xy_N2, data.xyz_N3
    nan_all_but_3 = xyz.copy()
    nan_all_but_3[3:] = np.nan
    behind = xyz.copy()
    # Mirror every point through the camera centre: same pixels, all behind the camera.
    centre = -data.cam_from_world[:3, :3].T @ data.cam_from_world[:3, 3]
    behind = 2 * centre - behind
    return {
        "three-points": (xy[:3], xyz[:3], "too-few-valid-points"),
        "no-points": (xy[:0], xyz[:0], "too-few-valid-points"),
        "nan-all-but-3": (xy, nan_all_but_3, "too-few-valid-points"),
        "all-nan": (xy * np.nan, xyz, "too-few-valid-points"),
        "identical-3d": (xy, np.repeat(xyz[:1], len(xyz), 0), "degenerate-points"),
        "identical-2d": (np.repeat(xy[:1], len(xy), 0), xyz, "degenerate-points"),
        "behind-camera": (xy, behind, None),
        "pure-noise": (rng.uniform(0, 640, (500, 2)), rng.normal(size=(500, 3)), None),
    }


@pytest.mark.parametrize("case", list(_degenerate_inputs()))
@pytest.mark.parametrize("solver", SOLVERS)
def test_degenerate_input_fails_cleanly(case, solver):
    xy, xyz, reason = _degenerate_inputs()[case]
    K = make_correspondences(np.random.default_rng(0), 1).K_33
    # A wrong pose explains a few percent of 500 structured points by chance
    # (measured: 33 for the mirrored scene); 100 is far above that.
    options = SolverOptions(min_inliers=100)
    est = solve_pose(xy, xyz, K, options, np.random.default_rng(0), solver)
    assert est.status == "failed"
    assert est.cam_from_world is None
    assert est.reason and " " not in est.reason
    assert est.inlier_mask.shape == (len(xy),) and not est.inlier_mask.any()
    if reason is not None:
        assert est.reason == reason


def test_behind_camera_data_is_really_behind():
    # Guard for the degenerate case above: the mirrored points project to the same pixels.
    data = make_correspondences(np.random.default_rng(17), 500, 0.0)
    xy, xyz, _ = _degenerate_inputs()["behind-camera"]
    uv, z = project(data.K_33, data.cam_from_world, xyz)
    assert np.all(z < 0)
    np.testing.assert_allclose(uv, xy, atol=1e-6)


def test_bad_options_and_solver_names():
    data = make_correspondences(np.random.default_rng(18), 100, 0.0)
    with pytest.raises(ConfigError, match="ours, opencv, pycolmap"):
        solve_pose(
            data.xy_N2, data.xyz_N3, data.K_33, SolverOptions(), np.random.default_rng(0), "x"
        )
    with pytest.raises(ConfigError, match="intrinsics"):
        solve_pose(
            data.xy_N2, data.xyz_N3, np.eye(3) * 0, SolverOptions(), np.random.default_rng(0)
        )
    for bad in ({"hypotheses": 0}, {"threshold_px": -1.0}, {"min_inliers": 3}, {"confidence": 1.0}):
        with pytest.raises(ConfigError):
            SolverOptions(**bad)


def test_inlier_counter_matches_float64_reprojection():
    data = make_correspondences(np.random.default_rng(19), N, 0.5, noise_px=3.0)
    rng = np.random.default_rng(1)
    # The true pose, slightly perturbed poses and random ones.
    hyps = [data.cam_from_world] + [random_cam_from_world(rng) for _ in range(20)]
    for s in (1e-3, 3e-3, 1e-2):
        T = data.cam_from_world.copy()
        T[:3, 3] += rng.normal(scale=s, size=3)
        hyps.append(T)
    hyps = np.stack(hyps)
    counts = InlierCounter(data.xy_N2, data.xyz_N3, data.K_33, 10.0).counts(hyps)
    uv = [project(data.K_33, T, data.xyz_N3) for T in hyps]
    for (uv_n, z), c in zip(uv, counts, strict=True):
        err = np.linalg.norm(uv_n - data.xy_N2, axis=1)
        # float32 scoring may differ only for points within 0.05 px of the threshold
        sure_in = np.sum((z > 0) & (err < 9.95))
        maybe_in = np.sum((z > 0) & (err < 10.05))
        assert sure_in <= c <= maybe_in


def test_sets_needed():
    assert sets_needed(1.0, 0.99) == 1.0
    assert sets_needed(0.0, 0.99) == np.inf
    # (1 - 0.5^4)^k = 1e-4 -> k = log(1e-4) / log(15/16) ~ 142.7
    assert sets_needed(0.5, 0.9999) == pytest.approx(142.7, abs=0.1)


def _with_near_outliers(seed: int):
    """600 correspondences with 0.5 px noise and 300 moved 4-8 px away from the image
    centre: all within the 10 px scoring threshold, the moved ones pulling a plain
    refinement along the optical axis."""
    rng = np.random.default_rng(seed)
    data = make_correspondences(rng, 900, 0.0, noise_px=0.5)
    xy = data.xy_N2.copy()
    near = rng.permutation(900)[:300]
    outward = xy[near] - data.K_33[:2, 2]
    outward /= np.linalg.norm(outward, axis=1, keepdims=True)
    xy[near] += outward * rng.uniform(4.0, 8.0, size=(300, 1))
    return data, xy


def test_adaptive_refinement_leaves_out_correspondences_a_good_pose_does_not_fit():
    data, xy = _with_near_outliers(21)
    errors = {}
    for adaptive in (False, True):
        options = SolverOptions(adaptive_refine=adaptive)
        est = solve_pose(xy, data.xyz_N3, data.K_33, options, np.random.default_rng(0))
        assert est.ok
        errors[adaptive] = pose_errors(est.cam_from_world, data.cam_from_world)
        # the reported inliers are those within the scoring threshold, either way
        assert est.num_inliers == 900
    # measured: 1.6 cm / 0.038 deg fixed, 0.04 cm / 0.006 deg adaptive
    assert errors[True][0] < errors[False][0] / 5
    assert errors[True][1] <= errors[False][1]  # the radial pull is on the translation


def test_adaptive_threshold_from_the_residuals():
    from reloc_cli.solver.ransac import ADAPTIVE_MIN_PX, ADAPTIVE_SCALE, adaptive_threshold

    errors = np.array([0.5, 1.0, 1.5, 2.0, 30.0, np.inf])
    # median of the four within 10 px is 1.25
    assert adaptive_threshold(errors, 10.0) == pytest.approx(ADAPTIVE_SCALE * 1.25)
    assert adaptive_threshold(errors, 2.0) == 2.0  # never above the scoring threshold
    assert adaptive_threshold(np.full(5, 0.01), 10.0) == ADAPTIVE_MIN_PX
    assert adaptive_threshold(np.full(5, np.inf), 10.0) == 10.0  # nothing within: unchanged


def test_no_refinement_rounds_means_no_adaptive_refinement_either():
    data, xy = _with_near_outliers(22)
    poses = [
        solve_pose(xy, data.xyz_N3, data.K_33, SolverOptions(refine_rounds=0, adaptive_refine=a),
                   np.random.default_rng(0)).cam_from_world
        for a in (False, True)
    ]  # fmt: skip
    np.testing.assert_array_equal(poses[0], poses[1])
