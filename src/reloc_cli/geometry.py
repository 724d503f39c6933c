"""Rigid transforms, quaternions, projection and pose errors (numpy, float64).

Conventions (docs/conventions.md):
- A pose is a 4x4 rigid transform named by direction: ``world_from_cam`` maps
  camera coordinates to world coordinates (what 7-Scenes pose files hold);
  ``cam_from_world`` is its inverse. Never a bare ``pose``.
- Camera axes are OpenCV's: x right, y down, z forward. Units are metres.
- Pixel centres lie at integer coordinates: the top-left pixel's centre is (0, 0)
  and the image spans [-0.5, W - 0.5] x [-0.5, H - 0.5].
- Quaternions are (w, x, y, z), w first, unit norm, w >= 0 when written.
- K is a full 3x3 matrix: fx != fy and any principal point are supported.
"""

from __future__ import annotations

import numpy as np

ROTATION_TOLERANCE = 1e-2
"""Largest accepted max-abs deviation of R^T R from I before re-orthonormalising.

7-Scenes poses are off by about 2e-4 (det about 0.9998); anything beyond 1e-2
is not a rotation that lost precision but a wrong matrix.
"""


def rigid(R_33: np.ndarray, t_3: np.ndarray) -> np.ndarray:
    """Build a 4x4 rigid transform from a rotation and a translation."""
    T = np.eye(4)
    T[:3, :3] = R_33
    T[:3, 3] = np.asarray(t_3, dtype=np.float64).reshape(3)
    return T


def invert_rigid(T_44: np.ndarray) -> np.ndarray:
    """Invert a rigid transform exactly (R^T, -R^T t), e.g. world_from_cam -> cam_from_world."""
    R = T_44[:3, :3]
    t = T_44[:3, 3]
    return rigid(R.T, -R.T @ t)


def transform_points(a_from_b_44: np.ndarray, points_b_N3: np.ndarray) -> np.ndarray:
    """Map points from frame b to frame a: (N, 3) -> (N, 3)."""
    pts = np.asarray(points_b_N3, dtype=np.float64)
    return pts @ a_from_b_44[:3, :3].T + a_from_b_44[:3, 3]


def rotation_deviation(R_33: np.ndarray) -> float:
    """Max-abs entry of R^T R - I, plus how far det(R) is from 1."""
    R = np.asarray(R_33, dtype=np.float64)
    return float(max(np.abs(R.T @ R - np.eye(3)).max(), abs(np.linalg.det(R) - 1.0)))


def orthonormalize_rotation(R_33: np.ndarray) -> np.ndarray:
    """Nearest rotation matrix (SVD projection onto SO(3))."""
    U, _, Vt = np.linalg.svd(np.asarray(R_33, dtype=np.float64))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def checked_rigid(T_44: np.ndarray, tolerance: float = ROTATION_TOLERANCE) -> np.ndarray:
    """Validate a 4x4 transform read from a file and re-orthonormalise its rotation.

    Raises ValueError (callers wrap it into an InputError naming the file) when the
    matrix has non-finite entries, a last row other than (0, 0, 0, 1), or a rotation
    block further than ``tolerance`` from a rotation.
    """
    T = np.asarray(T_44, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"expected a 4x4 matrix, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError("matrix has NaN or inf entries")
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        raise ValueError(f"last row is {T[3].tolist()}, expected [0, 0, 0, 1]")
    deviation = rotation_deviation(T[:3, :3])
    if deviation > tolerance:
        raise ValueError(
            f"rotation block is not a rotation (deviation {deviation:.3g} > {tolerance:g})"
        )
    return rigid(orthonormalize_rotation(T[:3, :3]), T[:3, 3])


def quat_wxyz_to_matrix(q_wxyz: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) -> 3x3 rotation. The input is normalised first."""
    q = np.asarray(q_wxyz, dtype=np.float64).reshape(4)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"quaternion {q.tolist()} has no direction")
    w, x, y, z = q / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat_wxyz(R_33: np.ndarray) -> np.ndarray:
    """3x3 rotation -> unit quaternion (w, x, y, z) with w >= 0 (Shepperd's method)."""
    R = np.asarray(R_33, dtype=np.float64)
    trace = np.trace(R)
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = np.array(
            [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
        )
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array(
            [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
        )
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array(
            [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
        )
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array(
            [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
        )
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def camera_center(world_from_cam_44: np.ndarray) -> np.ndarray:
    """The camera centre in world coordinates: the translation of world_from_cam."""
    return np.asarray(world_from_cam_44, dtype=np.float64)[:3, 3].copy()


def project(
    K_33: np.ndarray, cam_from_world_44: np.ndarray, points_world_N3: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Project world points: returns pixels (N, 2) and camera-frame depth z (N,).

    Points with z <= 0 get pixel coordinates of the mirrored ray (as the
    pinhole formula gives); callers decide what to do with them via z.
    """
    pts_cam = transform_points(cam_from_world_44, points_world_N3)
    z = pts_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = pts_cam[:, :2] / z[:, None]
    uv = xy @ K_33[:2, :2].T + K_33[:2, 2]
    return uv, z


def pixel_rays(K_33: np.ndarray, uv_N2: np.ndarray) -> np.ndarray:
    """Camera-frame ray directions with z = 1 for pixels (N, 2) -> (N, 3): K^-1 [u v 1]^T."""
    uv1 = np.concatenate([np.asarray(uv_N2, dtype=np.float64), np.ones((len(uv_N2), 1))], axis=1)
    return uv1 @ np.linalg.inv(K_33).T


def unproject(K_33: np.ndarray, uv_N2: np.ndarray, depth_N: np.ndarray) -> np.ndarray:
    """Pixels and their z-depth -> camera-frame points (N, 3)."""
    return pixel_rays(K_33, uv_N2) * np.asarray(depth_N, dtype=np.float64)[:, None]


def scale_intrinsics(K_33: np.ndarray, sx: float, sy: float | None = None) -> np.ndarray:
    """K for an image resized by (sx, sy), keeping the integer-pixel-centre convention.

    A pixel centre u maps to (u + 0.5) * sx - 0.5, so cx' = (cx + 0.5) sx - 0.5.
    """
    sy = sx if sy is None else sy
    K = np.asarray(K_33, dtype=np.float64).copy()
    K[0, 0] *= sx
    K[0, 1] *= sx
    K[1, 1] *= sy
    K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return K


def rotation_angle_deg(R_33: np.ndarray) -> float:
    """Angle of a rotation matrix in degrees, numerically safe near 0 and 180."""
    cos = np.clip((np.trace(R_33) - 1.0) / 2.0, -1.0, 1.0)
    # arccos loses precision near 0; use the chordal form there.
    if cos > 0.999:
        skew = np.array([R_33[2, 1] - R_33[1, 2], R_33[0, 2] - R_33[2, 0], R_33[1, 0] - R_33[0, 1]])
        return float(np.degrees(np.arcsin(min(1.0, np.linalg.norm(skew) / 2.0))))
    return float(np.degrees(np.arccos(cos)))


def pose_errors(
    est_cam_from_world_44: np.ndarray, gt_cam_from_world_44: np.ndarray
) -> tuple[float, float]:
    """Translation error (metres, distance of camera centres) and rotation error (degrees)."""
    est_world_from_cam = invert_rigid(est_cam_from_world_44)
    gt_world_from_cam = invert_rigid(gt_cam_from_world_44)
    t_err = float(np.linalg.norm(est_world_from_cam[:3, 3] - gt_world_from_cam[:3, 3]))
    r_err = rotation_angle_deg(est_cam_from_world_44[:3, :3] @ gt_cam_from_world_44[:3, :3].T)
    return t_err, r_err
