"""Levenberg-Marquardt refinement of cam_from_world on inlier correspondences.

Residuals are pixel reprojection errors with the full K (skew, fx != fy, any
principal point). The update is a left perturbation: cam_from_world <-
[Exp(omega) | v] cam_from_world, so d(X_cam)/d(omega) = -[X_cam]x, d(X_cam)/dv = I.
The Jacobian is built transposed, (6, 2N) contiguous, so J^T J is one small GEMM.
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


class _Problem:
    """Points in camera coordinates for one pose, their residuals and Jacobian."""

    def __init__(self, R, t, xyT_2N, xyzT_3N, K_33):
        self.K = K_33
        self.X, self.Y, self.Z = (R[k] @ xyzT_3N + t[k] for k in range(3))
        self.in_front = bool(np.all(self.Z > 0))
        with np.errstate(divide="ignore", invalid="ignore"):
            self.inv_z = 1.0 / self.Z
        self.x, self.y = self.X * self.inv_z, self.Y * self.inv_z
        r = np.empty((2, len(self.Z)))
        r[0] = K_33[0, 0] * self.x + K_33[0, 1] * self.y + K_33[0, 2] - xyT_2N[0]
        r[1] = K_33[1, 1] * self.y + K_33[1, 2] - xyT_2N[1]
        self.r = r.reshape(-1)
        self.cost = float(self.r @ self.r) if self.in_front else np.inf

    def jacobian_T(self) -> np.ndarray:
        """(6, 2N): rows d/d(omega_x, omega_y, omega_z, v_x, v_y, v_z); columns u then v."""
        fx, s, fy = self.K[0, 0], self.K[0, 1], self.K[1, 1]
        X, Y, Z, iz = self.X, self.Y, self.Z, self.inv_z
        N = len(Z)
        JT = np.empty((6, 2, N))
        # d(u, v)/d(X, Y, Z) = [[a, b, c], [0, e, f]]
        a, b, c = fx * iz, s * iz, -(fx * self.x + s * self.y) * iz
        e, f = fy * iz, -fy * self.y * iz
        # d(X_cam)/d(omega) columns: (0, -Z, Y), (Z, 0, -X), (-Y, X, 0)
        JT[0, 0] = -b * Z + c * Y
        JT[1, 0] = a * Z - c * X
        JT[2, 0] = -a * Y + b * X
        JT[0, 1] = -e * Z + f * Y
        JT[1, 1] = -f * X
        JT[2, 1] = e * X
        JT[3, 0], JT[4, 0], JT[5, 0] = a, b, c
        JT[3, 1], JT[4, 1], JT[5, 1] = 0.0, e, f
        return JT.reshape(6, 2 * N)


def refine_cam_from_world(
    cam_from_world_44: np.ndarray,
    xy_N2: np.ndarray,
    xyz_N3: np.ndarray,
    K_33: np.ndarray,
    iterations: int = 20,
) -> np.ndarray | None:
    """Minimise the squared pixel reprojection error over the given points.

    Returns the refined (4, 4) cam_from_world, or None when a point starts behind
    the camera or the normal equations are singular (a degenerate set).
    """
    xyT, xyzT = np.ascontiguousarray(xy_N2.T), np.ascontiguousarray(xyz_N3.T)
    R, t = cam_from_world_44[:3, :3].copy(), cam_from_world_44[:3, 3].copy()
    cur = _Problem(R, t, xyT, xyzT, K_33)
    if not cur.in_front:
        return None
    damping = 1e-6
    for _ in range(iterations):
        JT = cur.jacobian_T()
        H = JT @ JT.T
        g = JT @ cur.r
        if not np.all(np.isfinite(H)):
            return None
        while True:
            try:
                step = np.linalg.solve(H + damping * np.diag(np.diag(H)), -g)
            except np.linalg.LinAlgError:
                return None  # singular: a degenerate set
            if not np.all(np.isfinite(step)):
                return None
            dR = _so3_exp(step[:3])
            R_new, t_new = dR @ R, dR @ t + step[3:]
            new = _Problem(R_new, t_new, xyT, xyzT, K_33)
            if new.cost <= cur.cost or damping > 1e6:
                break
            damping *= 10.0
        if new.cost > cur.cost:
            break
        converged = cur.cost - new.cost <= 1e-10 * cur.cost or np.abs(step).max() < 1e-12
        R, t, cur = R_new, t_new, new
        damping = max(damping / 10.0, 1e-9)
        if converged:
            break
    U, _, Vt = np.linalg.svd(R)
    out = np.eye(4)
    out[:3, :3] = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    out[:3, 3] = t
    return out
