"""Levenberg-Marquardt refinement of cam_from_world on inlier correspondences.

Residuals are pixel reprojection errors with the full K (skew, fx != fy, any
principal point). The update is a left perturbation: cam_from_world <-
[Exp(omega) | v] cam_from_world, so d(X_cam)/d(omega) = -[X_cam]x, d(X_cam)/dv = I.
"""

from __future__ import annotations

import numpy as np


def _so3_exp(omega_3: np.ndarray) -> np.ndarray:
    theta = float(np.linalg.norm(omega_3))
    W = np.array(
        [
            [0.0, -omega_3[2], omega_3[1]],
            [omega_3[2], 0.0, -omega_3[0]],
            [-omega_3[1], omega_3[0], 0.0],
        ]
    )
    if theta < 1e-12:
        return np.eye(3) + W
    return np.eye(3) + np.sin(theta) / theta * W + (1.0 - np.cos(theta)) / theta**2 * (W @ W)


def _residuals(R: np.ndarray, t: np.ndarray, xy_N2, xyz_N3, K_33) -> tuple[np.ndarray, ...]:
    pts = xyz_N3 @ R.T + t
    z = pts[:, 2]
    x, y = pts[:, 0] / z, pts[:, 1] / z
    u = K_33[0, 0] * x + K_33[0, 1] * y + K_33[0, 2]
    v = K_33[1, 1] * y + K_33[1, 2]
    return pts, z, x, y, np.stack([u - xy_N2[:, 0], v - xy_N2[:, 1]], axis=1)


def _jacobian(pts_N3, z, x, y, K_33) -> np.ndarray:
    """(N, 2, 6) d(u, v) / d(omega, v)."""
    fx, s, fy = K_33[0, 0], K_33[0, 1], K_33[1, 1]
    inv_z = 1.0 / z
    # d(u, v) / d(X, Y, Z): (N, 2, 3)
    dp = np.zeros((len(z), 2, 3))
    dp[:, 0, 0] = fx * inv_z
    dp[:, 0, 1] = s * inv_z
    dp[:, 0, 2] = -(fx * x + s * y) * inv_z
    dp[:, 1, 1] = fy * inv_z
    dp[:, 1, 2] = -fy * y * inv_z
    X, Y, Z = (pts_N3[:, k : k + 1] for k in range(3))
    J = np.empty((len(z), 2, 6))
    # d(X_cam)/d(omega) = -[X_cam]x, whose columns are (0, -Z, Y), (Z, 0, -X), (-Y, X, 0)
    J[:, :, 0] = -dp[:, :, 1] * Z + dp[:, :, 2] * Y
    J[:, :, 1] = dp[:, :, 0] * Z - dp[:, :, 2] * X
    J[:, :, 2] = -dp[:, :, 0] * Y + dp[:, :, 1] * X
    J[:, :, 3:] = dp
    return J


def refine_cam_from_world(
    cam_from_world_44: np.ndarray,
    xy_N2: np.ndarray,
    xyz_N3: np.ndarray,
    K_33: np.ndarray,
    iterations: int = 20,
) -> np.ndarray | None:
    """Minimise the squared pixel reprojection error over the given points.

    Returns the refined (4, 4) cam_from_world, or None when a point would leave the
    front of the camera or the normal equations are singular (a degenerate set).
    """
    R, t = cam_from_world_44[:3, :3].copy(), cam_from_world_44[:3, 3].copy()
    pts, z, x, y, r = _residuals(R, t, xy_N2, xyz_N3, K_33)
    if np.any(z <= 0):
        return None
    cost = float(np.sum(r * r))
    damping = 1e-6
    for _ in range(iterations):
        J = _jacobian(pts, z, x, y, K_33).reshape(-1, 6)
        H = J.T @ J
        g = J.T @ r.reshape(-1)
        if not np.all(np.isfinite(H)) or np.linalg.cond(H) > 1e14:
            return None
        while True:
            step = np.linalg.solve(H + damping * np.diag(np.diag(H)), -g)
            dR = _so3_exp(step[:3])
            R_new, t_new = dR @ R, dR @ t + step[3:]
            new = _residuals(R_new, t_new, xy_N2, xyz_N3, K_33)
            new_cost = float(np.sum(new[4] ** 2)) if np.all(new[1] > 0) else np.inf
            if new_cost <= cost or damping > 1e6:
                break
            damping *= 10.0
        if new_cost > cost:
            break
        converged = cost - new_cost <= 1e-12 * (1.0 + cost) or np.abs(step).max() < 1e-12
        R, t, cost = R_new, t_new, new_cost
        pts, z, x, y, r = new
        damping = max(damping / 10.0, 1e-9)
        if converged:
            break
    U, _, Vt = np.linalg.svd(R)
    out = np.eye(4)
    out[:3, :3] = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    out[:3, 3] = t
    return out
