"""The vectorised P3P and its quartic solver against known geometry and OpenCV's P3P."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from helpers.pnp import random_cam_from_world
from reloc_cli.geometry import (
    invert_rigid,
    pose_errors,
    quat_wxyz_to_matrix,
    rigid,
    transform_points,
)
from reloc_cli.solver.p3p import p3p, quartic_real_roots


def _triangles(rng: np.random.Generator, S: int):
    """S random camera poses and triangles in front of them: (truth, bearings, world)."""
    truth, bearings, world = [], [], []
    for _ in range(S):
        cam_from_world = random_cam_from_world(rng)
        X_cam = rng.uniform([-1.5, -1.5, 1.0], [1.5, 1.5, 5.0], size=(3, 3))
        truth.append(cam_from_world)
        bearings.append(X_cam / np.linalg.norm(X_cam, axis=1, keepdims=True))
        world.append(transform_points(invert_rigid(cam_from_world), X_cam))
    return np.stack(truth), np.stack(bearings), np.stack(world)


def _reprojection_residual(T_44, bearings_33, world_33):
    X = transform_points(T_44, world_33)
    return np.abs(X / np.linalg.norm(X, axis=1, keepdims=True) - bearings_33).max()


def test_true_pose_among_solutions_and_every_solution_fits():
    truth, bearings, world = _triangles(np.random.default_rng(0), 500)
    T, valid = p3p(bearings, world)
    assert valid.any(axis=1).all()
    best = []
    for s in range(len(truth)):
        sols = T[s][valid[s]]
        for sol in sols:  # every returned solution is an exact P3P solution
            assert _reprojection_residual(sol, bearings[s], world[s]) < 1e-7
            X = transform_points(sol, world[s])
            assert np.all(X[:, 2] > 0) or np.all(np.einsum("ij,ij->i", X, bearings[s]) > 0)
        best.append(min(max(pose_errors(sol, truth[s])) for sol in sols))
    best = np.array(best)
    assert np.median(best) < 1e-9
    assert (best < 1e-6).mean() >= 0.99  # near-degenerate triangles lose some digits
    assert best.max() < 1e-3


def test_four_real_solutions_case():
    # A camera-frame triangle with four real P3P solutions (found by search; the
    # count depends only on the camera-frame geometry), placed in the world by an
    # arbitrary pose. All four must be real, fit exactly, and include the truth.
    X_cam = np.array([[0.47, -0.929, 2.494], [-1.395, -1.289, 1.631], [-0.954, 1.015, 1.976]])
    cam_from_world = rigid(quat_wxyz_to_matrix(np.array([0.9, 0.2, -0.1, 0.3])), [0.1, -2.0, 1.7])
    world = transform_points(invert_rigid(cam_from_world), X_cam)
    bearings = X_cam / np.linalg.norm(X_cam, axis=1, keepdims=True)
    T, valid = p3p(bearings[None], world[None])
    assert valid.sum() == 4
    errors = [max(pose_errors(T[0, k], cam_from_world)) for k in range(4)]
    assert min(errors) < 1e-9
    assert sorted(errors)[1] > 1.0  # the other three are genuinely different poses
    for k in range(4):
        assert _reprojection_residual(T[0, k], bearings, world) < 1e-9
        assert np.all(transform_points(T[0, k], world)[:, 2] > 0)
    n, _, _ = cv2.solveP3P(
        world, bearings[:, :2] / bearings[:, 2:], np.eye(3), None, flags=cv2.SOLVEPNP_P3P
    )
    assert n == 4


def test_symmetric_configuration_double_root():
    # Camera on the axis of an equilateral triangle: cos12 = cos23 and the true v = 1
    # make Grunert's u = N(v) / D(v) 0 / 0 at a double root of the quartic (whose
    # second solution has u < 0 here). The true pose must still come back.
    angles = np.deg2rad([90.0, 210.0, 330.0])
    world = np.stack([np.cos(angles), np.sin(angles), np.zeros(3)], axis=1)
    cam_from_world = np.eye(4)
    cam_from_world[:3, 3] = [0.0, 0.0, 1.2]
    X = transform_points(cam_from_world, world)
    bearings = X / np.linalg.norm(X, axis=1, keepdims=True)
    T, valid = p3p(bearings[None], world[None])
    sols = T[0][valid[0]]
    assert len(sols) >= 1
    for sol in sols:
        assert _reprojection_residual(sol, bearings, world) < 1e-6
    assert min(max(pose_errors(sol, cam_from_world)) for sol in sols) < 1e-6


def test_matches_opencv_p3p_solutions():
    # OpenCV as a reference only: each of its solutions must be one of ours.
    truth, bearings, world = _triangles(np.random.default_rng(1), 60)
    T, valid = p3p(bearings, world)
    matched = total = 0
    for s in range(len(truth)):
        pixels = bearings[s][:, :2] / bearings[s][:, 2:]
        n, rvecs, tvecs = cv2.solveP3P(world[s], pixels, np.eye(3), None, flags=cv2.SOLVEPNP_P3P)
        for r, t in zip(rvecs[:n], tvecs[:n], strict=True):
            ref = np.eye(4)
            ref[:3, :3] = cv2.Rodrigues(r)[0]
            ref[:3, 3] = t.ravel()
            if np.any(transform_points(ref, world[s])[:, 2] <= 0):
                continue
            total += 1
            dists = [max(pose_errors(ref, T[s, k])) for k in range(4) if valid[s, k]]
            matched += min(dists, default=np.inf) < 1e-4
    assert total > 60
    assert matched >= total - 1  # allow one near-degenerate disagreement


def test_degenerate_sets_are_invalid_not_errors():
    _truth, bearings, world = _triangles(np.random.default_rng(2), 2)
    world[0, 1] = world[0, 0]  # two coincident world points
    world[1, 2] = 0.5 * (world[1, 0] + world[1, 1])  # collinear
    with np.errstate(all="raise"):
        _, valid = p3p(bearings, world)
    assert not valid[:2].any()


def test_quartic_roots_known():
    # (v - 1)(v - 2)(v + 0.5)(v - 3) and (v^2 + 1)(v - 4)(v + 2)
    quartics = [
        np.poly([1.0, 2.0, -0.5, 3.0])[::-1],
        np.polymul([1, 0, 1], np.poly([4.0, -2.0]))[::-1],
    ]
    roots, valid = quartic_real_roots(np.array(quartics, dtype=float))
    np.testing.assert_allclose(np.sort(roots[0][valid[0]]), [-0.5, 1.0, 2.0, 3.0], atol=1e-10)
    assert valid[1].sum() == 2
    np.testing.assert_allclose(np.sort(roots[1][valid[1]]), [-2.0, 4.0], atol=1e-10)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-5, 5, allow_nan=False), min_size=4, max_size=4, unique=True))
def test_quartic_roots_property(true_roots):
    if min(abs(a - b) for i, a in enumerate(true_roots) for b in true_roots[i + 1 :]) < 1e-2:
        return  # near-double roots: conditioning, not correctness
    coeffs = np.poly(true_roots)[::-1] * 2.5
    roots, valid = quartic_real_roots(coeffs[None])
    assert valid.sum() == 4
    np.testing.assert_allclose(np.sort(roots[0]), np.sort(true_roots), atol=1e-6)


@pytest.mark.parametrize("S", [1, 7])
def test_shapes(S):
    _truth, bearings, world = _triangles(np.random.default_rng(3), S)
    T, valid = p3p(bearings, world)
    assert T.shape == (S, 4, 4, 4) and valid.shape == (S, 4)
