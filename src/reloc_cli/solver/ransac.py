"""Our RANSAC, as the paper describes it (Li et al. 2018, full-frame scene coordinates).

1. Draw minimal sets of 4 correspondences. P3P on the first three gives up to four
   poses; the fourth correspondence picks the one that reprojects it best, and the
   set is rejected when even that one misses it by more than the threshold (or puts
   it behind the camera). Sets are drawn in batches until ``hypotheses`` have passed,
   or ``max_sets_factor * hypotheses`` sets were tried.
2. Score every hypothesis by its inlier count under ``threshold_px``, all at once:
   the test |proj(X) - x|^2 < thr^2 z^2 is a quadratic form in the homogeneous world
   point, so it is one GEMM of per-hypothesis weights (H, 40) with per-point
   features (40, N), plus a (H, 4) x (4, N) GEMM for the depth sign.
3. Refine the best hypothesis on its inliers (Levenberg-Marquardt), re-collect the
   inliers, and repeat while the set grows (at most ``refine_rounds`` rounds).
4. ``adaptive_refine`` (the default; not in the paper): refine again on the
   correspondences within tau = ``ADAPTIVE_SCALE`` x the median residual of the
   inliers (at least ``ADAPTIVE_MIN_PX``, at most ``threshold_px``), tau re-estimated
   after each round, until the set stops changing (at most ``refine_rounds`` rounds).
   The scoring threshold has to admit the worst correspondences a good pose still
   has; the refinement should weigh only the ones it fits well, and how well that is
   depends on the network, so the scale comes from the residuals themselves.

Inputs are already finite (``base.solve_pose`` filters them).
"""

from __future__ import annotations

import numpy as np

from reloc_cli.solver.base import (
    PoseEstimate,
    SolverOptions,
    failed,
    reprojection_errors,
    reprojection_inliers,
)
from reloc_cli.solver.p3p import frames_to_cam_from_world, p3p_distances, triangle_frame
from reloc_cli.solver.refine import refine_cam_from_world

_SCORE_CHUNK = 32  # hypotheses per GEMM: keeps the (chunk, N) error block in cache
_FIRST_BATCH = 128  # sets in the first batch when stopping early (w = 0.5 needs 143)
_MIN_BATCH = 64  # smaller batches cost more in numpy call overhead than they save
ADAPTIVE_SCALE = 2.0
"""Step 4's threshold over the inliers' median residual: for Gaussian pixel noise the
residual's median is 1.18 sigma, so tau is about 2.4 sigma and keeps ~94% of the
correspondences that follow the noise."""
ADAPTIVE_MIN_PX = 1.0


def draw_minimal_sets(rng: np.random.Generator, num_points: int, num_sets: int) -> np.ndarray:
    """(num_sets, 4) indices, four distinct ones per row."""
    sets = rng.integers(0, num_points, size=(num_sets, 4))
    while True:
        a, b, c, d = sets.T
        dup = (a == b) | (a == c) | (a == d) | (b == c) | (b == d) | (c == d)
        if not dup.any():
            return sets
        sets[dup] = rng.integers(0, num_points, size=(int(dup.sum()), 4))


def hypotheses_from_sets(
    sets_S4: np.ndarray,
    bearings_N3: np.ndarray,
    xy_N2: np.ndarray,
    xyz_N3: np.ndarray,
    K_33: np.ndarray,
    threshold_px: float,
) -> tuple[np.ndarray, np.ndarray]:
    """P3P on the first three points of each set, the fourth to choose and verify.

    Returns (cam_from_world_M44, accepted set indices (M,)).
    """
    S = len(sets_S4)
    P = xyz_N3[sets_S4]  # (S, 4, 3)
    dist_S43, valid_S4 = p3p_distances(bearings_N3[sets_S4[:, :3]], P[:, :3])
    # World side once per set: the triangle frame and the fourth point in it.
    Pw = [tuple(np.ascontiguousarray(P[:, i, k]) for k in range(3)) for i in range(4)]
    with np.errstate(invalid="ignore", divide="ignore"):
        F_world = triangle_frame(*Pw[:3])
    d4 = tuple(Pw[3][k] - Pw[0][k] for k in range(3))
    w4_S = [F_world[a][0] * d4[0] + F_world[a][1] * d4[1] + F_world[a][2] * d4[2] for a in range(3)]
    # Camera side per valid candidate (compacted: about 1.5 of the 4 slots are valid).
    set_idx, slot = np.nonzero(valid_S4)
    if len(set_idx) == 0:
        return np.zeros((0, 4, 4)), np.zeros(0, np.int64)
    ids = sets_S4[set_idx]
    dist = dist_S43[set_idx, slot]  # (M, 3)
    X = [tuple(dist[:, i] * bearings_N3[ids[:, i], k] for k in range(3)) for i in range(3)]
    w4 = [c[set_idx] for c in w4_S]
    with np.errstate(invalid="ignore", divide="ignore"):
        F_cam = triangle_frame(*X)
        X4 = [
            X[0][k] + w4[0] * F_cam[0][k] + w4[1] * F_cam[1][k] + w4[2] * F_cam[2][k]
            for k in range(3)
        ]
        x, y = X4[0] / X4[2], X4[1] / X4[2]
        du = K_33[0, 0] * x + K_33[0, 1] * y + K_33[0, 2] - xy_N2[ids[:, 3], 0]
        dv = K_33[1, 1] * y + K_33[1, 2] - xy_N2[ids[:, 3], 1]
        err2 = du * du + dv * dv
    # The candidate that fits the fourth point best, per set; a miss rejects the set.
    err2_S4 = np.full((S, 4), np.inf)
    err2_S4[set_idx, slot] = np.where((X4[2] > 0) & np.isfinite(err2), err2, np.inf)
    best_slot = np.argmin(err2_S4, axis=1)
    keep = np.flatnonzero(err2_S4[np.arange(S), best_slot] < threshold_px * threshold_px)
    if len(keep) == 0:
        return np.zeros((0, 4, 4)), np.zeros(0, np.int64)
    # Back to candidate rows: position of (set, slot) in the compacted arrays.
    row_of = np.full((S, 4), -1)
    row_of[set_idx, slot] = np.arange(len(set_idx))
    rows = row_of[keep, best_slot[keep]]
    cam_from_world = frames_to_cam_from_world(
        tuple(tuple(c[rows] for c in e) for e in F_cam),
        tuple(tuple(c[keep] for c in e) for e in F_world),
        tuple(c[rows] for c in X[0]),
        tuple(c[keep] for c in Pw[0]),
    )
    ok = np.isfinite(cam_from_world).all(axis=(1, 2))
    return cam_from_world[ok], keep[ok]


def _normalisers(xyz_N3: np.ndarray, K_33: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """Similarity transforms that bring pixels and world points to O(1) for float32 scoring.

    Pixels: (u - cx) / f, (v - cy) / f with f the mean focal length (a uniform scale,
    so errors stay isotropic). World points: minus their median, over the median
    distance from it (robust to wild outlier predictions; a subsample suffices).
    """
    s = 0.5 * (K_33[0, 0] + K_33[1, 1])
    A_pix = np.array([[1 / s, 0, -K_33[0, 2] / s], [0, 1 / s, -K_33[1, 2] / s], [0, 0, 1]])
    sub = xyz_N3[:: max(1, len(xyz_N3) // 1024)]
    mu = np.median(sub, axis=0)
    sigma = float(np.median(np.sqrt(np.sum((sub - mu) ** 2, axis=1))))
    sigma = sigma if sigma > 1e-12 else 1.0
    B_world = np.eye(4)
    B_world[:3, :3] *= sigma
    B_world[:3, 3] = mu
    return A_pix, s, B_world


class InlierCounter:
    """Counts inliers of many hypotheses over all N points with two GEMMs per chunk."""

    _PAIRS = tuple((a, b) for a in range(4) for b in range(a, 4))

    def __init__(
        self, xy_N2: np.ndarray, xyz_N3: np.ndarray, K_33: np.ndarray, threshold_px: float
    ):
        A_pix, s, B_world = _normalisers(xyz_N3, K_33)
        self.K, self.A_pix, self.B_world = K_33, A_pix, B_world
        N = len(xy_N2)
        homog = np.ones((4, N), np.float32)  # normalised homogeneous world points
        homog[:3] = ((xyz_N3 - B_world[:3, 3]) / B_world[0, 0]).T
        x = ((xy_N2[:, 0] - K_33[0, 2]) / s).astype(np.float32)
        y = ((xy_N2[:, 1] - K_33[1, 2]) / s).astype(np.float32)
        radial = x * x + y * y - np.float32((threshold_px / s) ** 2)
        features = np.empty((40, N), np.float32)  # quadratic monomials times 1, x, y, radial
        for k, (a, b) in enumerate(self._PAIRS):
            np.multiply(homog[a], homog[b], out=features[k])
        quad = features[:10]
        np.multiply(quad, x, out=features[10:20])
        np.multiply(quad, y, out=features[20:30])
        np.multiply(quad, radial, out=features[30:40])
        self.features, self.homog = features, homog

    def _weights(self, cam_from_world_H44: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # Normalised projection m = A_pix K [R | t] B_world, scaled to unit norm.
        P = self.A_pix @ self.K @ cam_from_world_H44[:, :3, :] @ self.B_world  # (H, 3, 4)
        P = P / np.linalg.norm(P, axis=(1, 2), keepdims=True)
        m0, m1, m2 = P[:, 0], P[:, 1], P[:, 2]

        def coef(mi, mj):
            return np.stack(
                [
                    mi[:, a] * mj[:, b] + (mi[:, b] * mj[:, a] if a != b else 0.0)
                    for a, b in self._PAIRS
                ],
                axis=1,
            )

        # E = p0^2 + p1^2 - 2 x p0 p2 - 2 y p1 p2 + (x^2 + y^2 - tau^2) p2^2, p_i = m_i . X
        w = np.concatenate(
            [coef(m0, m0) + coef(m1, m1), -2 * coef(m0, m2), -2 * coef(m1, m2), coef(m2, m2)], 1
        )
        # Contiguous float32: matmul falls back to a slow non-BLAS loop on strided input.
        return np.ascontiguousarray(w, np.float32), np.ascontiguousarray(m2, np.float32)

    def counts(self, cam_from_world_H44: np.ndarray) -> np.ndarray:
        """(H,) inlier counts (float32 scoring: exact except within ~0.1 px of the threshold)."""
        w, m2 = self._weights(cam_from_world_H44)
        out = np.empty(len(w), np.int64)
        for a in range(0, len(w), _SCORE_CHUNK):
            err = w[a : a + _SCORE_CHUNK] @ self.features
            inl = err < 0
            inl &= (m2[a : a + _SCORE_CHUNK] @ self.homog) > 0
            out[a : a + _SCORE_CHUNK] = np.count_nonzero(inl, axis=1)
        return out


def sets_needed(inlier_ratio: float, confidence: float) -> float:
    """Minimal sets of 4 to draw for one all-inlier set with the given confidence."""
    w4 = inlier_ratio**4
    if w4 >= 1.0:
        return 1.0
    if w4 <= 0.0:
        return np.inf
    return float(np.log1p(-confidence) / np.log1p(-w4))


def _bearings(xy_N2: np.ndarray, K_33: np.ndarray) -> np.ndarray:
    rays = np.concatenate([xy_N2, np.ones((len(xy_N2), 1))], 1) @ np.linalg.inv(K_33).T
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def best_hypothesis(
    xy_N2, xyz_N3, K_33, options: SolverOptions, rng
) -> tuple[np.ndarray | None, int, int, int]:
    """Draw, verify and score hypotheses batch by batch.

    Stops when ``options.hypotheses`` hypotheses were scored, when
    ``max_sets_factor * hypotheses`` sets were drawn, or (``early_stop``) when the
    best inlier ratio w so far makes a better all-inlier set unlikely:
    (1 - w^4)^drawn < 1 - confidence.

    Returns (best cam_from_world or None, its inlier count, hypotheses scored, sets drawn).
    """
    N = len(xy_N2)
    bearings = _bearings(xy_N2, K_33)
    counter = InlierCounter(xy_N2, xyz_N3, K_33, options.threshold_px)
    max_sets = options.max_sets_factor * options.hypotheses
    best, best_count, scored, drawn = None, -1, 0, 0
    # With early stopping, start small: at low outlier ratios a few sets suffice.
    batch = min(options.hypotheses, _FIRST_BATCH) if options.early_stop else options.hypotheses
    while scored < options.hypotheses and drawn < max_sets:
        batch = min(batch, max_sets - drawn)
        sets = draw_minimal_sets(rng, N, batch)
        drawn += batch
        hyps, _ = hypotheses_from_sets(sets, bearings, xy_N2, xyz_N3, K_33, options.threshold_px)
        hyps = hyps[: options.hypotheses - scored]
        if len(hyps):
            counts = counter.counts(hyps)
            i = int(np.argmax(counts))
            if counts[i] > best_count:
                best, best_count = hyps[i], int(counts[i])
            scored += len(hyps)
        # Size the next batch from the acceptance rate so far, and (early_stop) from
        # the sets still needed for the confidence.
        rate = max(scored / drawn, 1.0 / max_sets)
        batch = 1.2 * (options.hypotheses - scored) / rate
        if options.early_stop and best_count > 0:
            still_needed = sets_needed(best_count / N, options.confidence) - drawn
            if still_needed <= 0:
                break
            batch = min(batch, still_needed)
        batch = int(np.clip(batch, _MIN_BATCH, 4 * options.hypotheses))
    return best, best_count, scored, drawn


def solve(
    xy_N2: np.ndarray, xyz_N3: np.ndarray, K_33: np.ndarray, options: SolverOptions, rng
) -> PoseEstimate:
    N = len(xy_N2)
    cam_from_world, _, scored, drawn = best_hypothesis(xy_N2, xyz_N3, K_33, options, rng)
    if cam_from_world is None:
        return failed(
            N,
            "no-valid-hypothesis",
            f"none of {drawn} minimal sets gave a pose that fits its fourth point "
            "with all points in front of the camera",
        )
    mask = reprojection_inliers(cam_from_world, xy_N2, xyz_N3, K_33, options.threshold_px)
    for _ in range(options.refine_rounds):
        refined = refine_cam_from_world(cam_from_world, xy_N2[mask], xyz_N3[mask], K_33)
        if refined is None:
            break
        new_mask = reprojection_inliers(refined, xy_N2, xyz_N3, K_33, options.threshold_px)
        if new_mask.sum() < mask.sum():
            break  # refinement lost support: keep the previous pose
        grew = new_mask.sum() > mask.sum()
        cam_from_world, mask = refined, new_mask
        if not grew:
            break
    if options.adaptive_refine:
        cam_from_world = refine_adaptive(cam_from_world, xy_N2, xyz_N3, K_33, options)
        mask = reprojection_inliers(cam_from_world, xy_N2, xyz_N3, K_33, options.threshold_px)
    n_inl = int(mask.sum())
    if n_inl < options.min_inliers:
        return failed(
            N,
            "too-few-inliers",
            f"best of {scored} hypotheses has {n_inl} inliers (< {options.min_inliers})",
        )
    return PoseEstimate(cam_from_world, mask, "ok", "", n_inl)


def adaptive_threshold(errors_N: np.ndarray, threshold_px: float) -> float:
    """Step 4's tau from the residuals of all correspondences (px): ADAPTIVE_SCALE x the
    median of those within threshold_px, clipped to [ADAPTIVE_MIN_PX, threshold_px]."""
    inl = errors_N[errors_N < threshold_px]
    if len(inl) == 0:
        return threshold_px
    return float(np.clip(ADAPTIVE_SCALE * np.median(inl), ADAPTIVE_MIN_PX, threshold_px))


def refine_adaptive(
    cam_from_world_44: np.ndarray,
    xy_N2: np.ndarray,
    xyz_N3: np.ndarray,
    K_33: np.ndarray,
    options: SolverOptions,
) -> np.ndarray:
    """Step 4 (module docstring): the pose refined on the correspondences within the
    threshold its own residuals give, re-estimated each round. Keeps the input pose
    when fewer than ``min_inliers`` fall within tau or the refinement fails."""
    pose, previous = cam_from_world_44, None
    for _ in range(options.refine_rounds):
        errors = reprojection_errors(pose, xy_N2, xyz_N3, K_33)
        mask = errors < adaptive_threshold(errors, options.threshold_px)
        if mask.sum() < options.min_inliers or (
            previous is not None and np.array_equal(mask, previous)
        ):
            break
        refined = refine_cam_from_world(pose, xy_N2[mask], xyz_N3[mask], K_33)
        if refined is None:
            break
        pose, previous = refined, mask
    return pose
