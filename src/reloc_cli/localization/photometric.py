"""Pose refinement after RANSAC by direct alignment to nearby training frames.

Not in the paper (its poses end at RANSAC and the refinement on the inliers). On
real images the network's pose is often centimetres to decimetres off; this step
closes the last centimetres with what `prepare` derived from the training images
and poses alone: each training frame's dense depth (``scene.dense``). Its constants
were chosen on validation frames (docs/results.md, "The refinement").

For a query with RANSAC's cam_from_world T0:

1. References: the ``refs`` training frames with dense depth whose camera centre is
   nearest T0's and whose optical axis is within 30 degrees of it.
2. Points: up to ``points`` pixels of each reference with a kept depth and an image
   gradient above 0.01 per pixel (grey in [0, 1]), as world points X with the
   reference's intensity at every pyramid level.
3. Gauss-Newton over the query's pose (a left increment in the camera frame) and a
   gain and bias per reference, minimising the Huber (0.04) sum of
   I_query(pi(T X)) - (gain_r I_ref + bias_r) over the points that project inside
   the query, ``iterations`` steps per level of a pyramid, coarse to fine, at the
   scale of the dense maps. The pyramid has as many levels as keep its coarsest
   image at least ``MIN_COARSE_WIDTH`` pixels wide (``levels`` fixes it).
4. The refined pose is kept only when it lies at most ``max_move_m`` and 10
   degrees from T0, at least 50 points stayed in view, and the query's intensities
   at the points correlate with the references' by at least 0.5 and by more than at
   the round's start (Pearson, per point, pooled); otherwise T0 stands
   (``RefineResult.reason`` says why).
5. A kept pose is refined again from step 1 (references chosen anew, nearest it),
   up to ``rounds`` rounds in all; a round that is not kept (step 4, the move
   still counted from T0) ends the rounds with the last kept pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from reloc_cli.data.frame import Frame
from reloc_cli.data.images import gray_at
from reloc_cli.geometry import invert_rigid, pose_errors, scale_intrinsics
from reloc_cli.scene.data import DenseDepth

HUBER = 0.04
MIN_GRADIENT = 0.01
MIN_POINTS = 50
MAX_TURN_DEG = 10.0
MIN_CORRELATION = 0.5
MIN_COARSE_WIDTH = 32
"""The coarsest pyramid level is at least this wide (pixels): 4 levels on 270x180
dense maps, 3 on 160x120 (docs/results.md, "The refinement")."""


@dataclass(frozen=True)
class RefineOptions:
    refs: int = 3
    points: int = 3000
    levels: int | None = None  # None: pyramid_levels(map width)
    iterations: int = 20
    max_move_m: float = 0.5  # from T0, all rounds together
    rounds: int = 2


def pyramid_levels(width: int, levels: int | None = None) -> int:
    """``levels``, or as many levels as keep the coarsest at least MIN_COARSE_WIDTH
    pixels wide (at least 1) for an image ``width`` pixels wide."""
    if levels is not None:
        return levels
    n = 1
    while width // 2**n >= MIN_COARSE_WIDTH:
        n += 1
    return n


@dataclass(frozen=True)
class RefineResult:
    cam_from_world: np.ndarray  # (4, 4): refined, or T0 when not kept
    refined: bool
    reason: str  # "" when refined
    moved_m: float  # from T0, over all kept rounds
    turned_deg: float
    rounds: int = 0  # rounds kept


@dataclass(frozen=True)
class _Reference:
    points_world_N3: np.ndarray
    intensity_per_level: list[np.ndarray]  # (N,) at each pyramid level


def _pyramid(img_HW: np.ndarray, levels: int) -> list[np.ndarray]:
    out = [img_HW]
    for _ in range(levels - 1):
        h, w = out[-1].shape
        out.append(
            cv2.resize(out[-1], (max(1, w // 2), max(1, h // 2)), interpolation=cv2.INTER_AREA)
        )
    return out


def _sample(img_HW: np.ndarray, u_N: np.ndarray, v_N: np.ndarray) -> np.ndarray:
    """Bilinear values at pixel positions (integer-pixel-centre convention)."""
    if len(u_N) == 0:
        return np.zeros(0, np.float32)
    return cv2.remap(img_HW, u_N.astype(np.float32)[None], v_N.astype(np.float32)[None],
                     cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)[0]  # fmt: skip


def _gradients(img_HW: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return (cv2.Sobel(img_HW, cv2.CV_32F, 1, 0, ksize=3) / 8,
            cv2.Sobel(img_HW, cv2.CV_32F, 0, 1, ksize=3) / 8)  # fmt: skip


def _rotation(w_3: np.ndarray) -> np.ndarray:
    R, _ = cv2.Rodrigues(np.asarray(w_3, np.float64).reshape(3, 1))
    return R


def _project(
    X_N3: np.ndarray, cam_from_world: np.ndarray, K: np.ndarray, size_WH: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Camera points Xc (N, 3), pixels u, v (N,) and the mask of those in front and
    inside the image with a 1-2 px margin (N,) bool."""
    Xc = X_N3 @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
    Z = Xc[:, 2]
    ok = Z > 0.05
    Zs = np.where(ok, Z, 1.0)
    u = K[0, 0] * Xc[:, 0] / Zs + K[0, 2]
    v = K[1, 1] * Xc[:, 1] / Zs + K[1, 2]
    W, H = size_WH
    ok &= (u > 1) & (u < W - 2) & (v > 1) & (v < H - 2)
    return Xc, u, v, ok


def correlation(
    img_HW: np.ndarray, K: np.ndarray, cam_from_world: np.ndarray, references: list[_Reference]
) -> float:
    """Pearson correlation of the query's intensities at the references' projected
    points (level 0) with theirs; -1 with fewer than MIN_POINTS in view."""
    X_N3 = np.concatenate([r.points_world_N3 for r in references])
    I_ref = np.concatenate([r.intensity_per_level[0] for r in references])
    _, u, v, ok = _project(X_N3, cam_from_world, K, (img_HW.shape[1], img_HW.shape[0]))
    if ok.sum() < MIN_POINTS:
        return -1.0
    c = np.corrcoef(_sample(img_HW, u[ok], v[ok]), I_ref[ok])[0, 1]
    return float(c) if np.isfinite(c) else -1.0


def align(
    query_pyramid: list[np.ndarray],
    K_query: np.ndarray,
    cam_from_world_0: np.ndarray,
    references: list[_Reference],
    iterations: int,
) -> np.ndarray | None:
    """Step 3: the refined cam_from_world (4, 4), or None when fewer than MIN_POINTS
    project into the query. K_query is at level 0."""
    T = np.asarray(cam_from_world_0, np.float64).copy()
    n_ref = len(references)
    gain, bias = np.ones(n_ref), np.zeros(n_ref)
    X_N3 = np.concatenate([r.points_world_N3 for r in references])
    owner_N = np.concatenate([np.full(len(r.points_world_N3), i) for i, r in enumerate(references)])
    base_w, base_h = query_pyramid[0].shape[1], query_pyramid[0].shape[0]
    for level in reversed(range(len(query_pyramid))):
        img = query_pyramid[level]
        H, W = img.shape
        K = scale_intrinsics(K_query, W / base_w, H / base_h)
        fx, fy = K[0, 0], K[1, 1]
        gx_HW, gy_HW = _gradients(img)
        I_ref_N = np.concatenate([r.intensity_per_level[level] for r in references])
        for _ in range(iterations):
            Xc, u, v, ok = _project(X_N3, T, K, (W, H))
            if ok.sum() < MIN_POINTS:
                return None
            X, Y, iz = Xc[ok, 0], Xc[ok, 1], 1.0 / Xc[ok, 2]
            o = owner_N[ok]
            uu, vv = u[ok], v[ok]
            r_N = _sample(img, uu, vv) - (gain[o] * I_ref_N[ok] + bias[o])
            gx, gy = _sample(gx_HW, uu, vv), _sample(gy_HW, uu, vv)
            x, y = X * iz, Y * iz
            # d(u, v) / d(translation, rotation) for Xc' = Xc + t + w x Xc
            du = np.stack(
                [fx * iz, 0 * iz, -fx * x * iz, -fx * x * y, fx * (1 + x * x), -fx * y], 1
            )
            dv = np.stack([0 * iz, fy * iz, -fy * y * iz, -fy * (1 + y * y), fy * x * y, fy * x], 1)
            J = np.zeros((len(r_N), 6 + 2 * n_ref))
            J[:, :6] = gx[:, None] * du + gy[:, None] * dv
            rows = np.arange(len(r_N))
            J[rows, 6 + 2 * o] = -I_ref_N[ok]
            J[rows, 7 + 2 * o] = -1.0
            a = np.abs(r_N)
            w = np.where(a < HUBER, 1.0, HUBER / np.maximum(a, 1e-12))
            Jw = J * w[:, None]
            A = Jw.T @ J
            A += 1e-6 * np.trace(A) / len(A) * np.eye(len(A))
            delta = -np.linalg.solve(A, Jw.T @ r_N)
            R = _rotation(delta[3:6])
            T_new = np.eye(4)
            T_new[:3, :3] = R @ T[:3, :3]
            T_new[:3, 3] = R @ T[:3, 3] + delta[:3]
            T = T_new
            gain += delta[6::2]
            bias += delta[7::2]
            if np.linalg.norm(delta[:3]) < 1e-5 and np.linalg.norm(delta[3:6]) < 1e-6:
                break
    return T


class PhotometricRefiner:
    """Refines query poses against the training frames of ``dense`` (module docstring)."""

    def __init__(
        self,
        frames: list[Frame],
        dense: DenseDepth,
        options: RefineOptions = RefineOptions(),
        seed: int = 0,
    ) -> None:
        self.frames = frames
        self.dense = dense
        self.options = options
        self.seed = seed
        world_from_cam = np.stack([frames[int(f)].world_from_cam for f in dense.frames_F])
        self._centres_F3 = world_from_cam[:, :3, 3] if len(world_from_cam) else np.zeros((0, 3))
        self._axes_F3 = world_from_cam[:, :3, 2] if len(world_from_cam) else np.zeros((0, 3))
        self._cache: dict[int, _Reference | None] = {}
        self.levels = pyramid_levels(self.map_size[0], options.levels)

    @property
    def map_size(self) -> tuple[int, int]:
        """(W, H) of the dense maps: queries are aligned at this size."""
        return self.dense.depth_FHW.shape[2], self.dense.depth_FHW.shape[1]

    def _reference(self, position: int) -> _Reference | None:
        if position in self._cache:
            return self._cache[position]
        frame = self.frames[int(self.dense.frames_F[position])]
        gray, _ = gray_at(frame, self.dense.scale)
        depth = self.dense.depth_FHW[position]
        K = self.dense.K_F33[position]
        ref = None
        if gray.shape == depth.shape and np.isfinite(depth).any():
            gx, gy = _gradients(gray)
            vv, uu = np.nonzero(np.isfinite(depth) & (np.hypot(gx, gy) > MIN_GRADIENT))
            if len(uu) > self.options.points:
                rng = np.random.default_rng([self.seed, position])
                pick = rng.choice(len(uu), self.options.points, replace=False)
                uu, vv = uu[pick], vv[pick]
            z = depth[vv, uu].astype(np.float64)
            X_cam = np.stack([(uu - K[0, 2]) / K[0, 0] * z, (vv - K[1, 2]) / K[1, 1] * z, z], 1)
            wc = frame.world_from_cam
            pyr = _pyramid(gray, self.levels)
            levels = []
            for img in pyr:
                s = img.shape[1] / gray.shape[1]
                levels.append(_sample(img, (uu + 0.5) * s - 0.5, (vv + 0.5) * s - 0.5))
            if len(uu):
                ref = _Reference(X_cam @ wc[:3, :3].T + wc[:3, 3], levels)
        self._cache[position] = ref
        return ref

    def references_for(self, cam_from_world: np.ndarray) -> list[int]:
        """Step 1: positions in ``dense`` of the nearest references."""
        world_from_cam = invert_rigid(cam_from_world)
        if len(self._centres_F3) == 0:
            return []
        d = np.linalg.norm(self._centres_F3 - world_from_cam[:3, 3], axis=1)
        facing = self._axes_F3 @ world_from_cam[:3, 2] > np.cos(np.radians(30))
        order = [int(i) for i in np.argsort(d, kind="stable") if facing[i]]
        return order[: self.options.refs]

    def refine(
        self, gray_HW: np.ndarray, K: np.ndarray, cam_from_world_0: np.ndarray
    ) -> RefineResult:
        """Refine T0 for a query grey image (at ``map_size``) with intrinsics K (3, 3):
        steps 1-4 for up to ``rounds`` rounds (step 5)."""
        T0 = np.asarray(cam_from_world_0, np.float64)
        pyramid = _pyramid(gray_HW, self.levels)
        T, kept = T0, 0
        for _ in range(self.options.rounds):
            T_next, reason = self._round(pyramid, K, T)
            if reason:
                if kept == 0:
                    moved, turned = pose_errors(T_next, T) if T_next is not None else (0.0, 0.0)
                    return RefineResult(T0, False, reason, moved, turned)
                break
            if kept and not self._within_reach(T_next, T0):
                break  # the rounds together moved too far from T0
            T, kept = T_next, kept + 1
        moved, turned = pose_errors(T, T0)
        return RefineResult(T, True, "", moved, turned, kept)

    def _within_reach(self, T: np.ndarray, T0: np.ndarray) -> bool:
        moved, turned = pose_errors(T, T0)
        return moved <= self.options.max_move_m and turned <= MAX_TURN_DEG

    def _round(
        self, pyramid: list[np.ndarray], K: np.ndarray, start: np.ndarray
    ) -> tuple[np.ndarray | None, str]:
        """Steps 1-4 from the round's start pose: (the refined pose, "") when kept,
        else (the pose it reached or None, why it is not kept). ``refine`` checks the
        move from T0 as well."""
        refs = [r for p in self.references_for(start) if (r := self._reference(p)) is not None]
        if not refs:
            return None, "no reference frame faces this pose"
        T = align(pyramid, K, start, refs, self.options.iterations)
        if T is None:
            return None, "too few reference points in view"
        if not np.isfinite(T).all():
            return None, "did not converge"
        if not self._within_reach(T, start):
            return T, "moved too far"
        before, after = (correlation(pyramid[0], K, P, refs) for P in (start, T))
        if after < MIN_CORRELATION or after <= before:
            return T, "images do not agree there"
        return T, ""

    def refine_frame_image(
        self, rgb_HW3: np.ndarray, K_native: np.ndarray, cam_from_world_0: np.ndarray
    ) -> RefineResult:
        """Refine for a query RGB image (any size): resized to ``map_size`` first."""
        w, h = self.map_size
        small = cv2.resize(rgb_HW3, (w, h), interpolation=cv2.INTER_AREA)
        gray = cv2.cvtColor(small, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
        K = scale_intrinsics(K_native, w / rgb_HW3.shape[1], h / rgb_HW3.shape[0])
        return self.refine(gray, K, cam_from_world_0)
