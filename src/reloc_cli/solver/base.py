"""The solver interface: 2D-3D correspondences -> cam_from_world, and the registry.

Every solver has the same shape, ``(xy_N2, xyz_N3, K_33, options, rng) ->
PoseEstimate``, so ``--solver`` is a lookup. Input checks common to all solvers
(finite values, at least 4 points, not all identical) happen here, once; a
degenerate input gives ``status='failed'`` with a reason, never an exception and
never a made-up pose.
"""

from __future__ import annotations

import importlib
import math
from dataclasses import dataclass, field

import numpy as np

from reloc_cli.errors import ConfigError
from reloc_cli.options import Check, at_least, non_negative, option, settle

SOLVERS = ("ours", "opencv", "pycolmap")
_MODULES = {
    "ours": "reloc_cli.solver.ransac",
    "opencv": "reloc_cli.solver.opencv_solver",
    "pycolmap": "reloc_cli.solver.pycolmap_solver",
}
MIN_POINTS = 4


@dataclass(frozen=True)
class SolverOptions:
    """Options shared by every solver (each maps them onto its own parameters); each
    field is one option (``reloc_cli.options``) of `reloc localize`."""

    hypotheses: int = option(
        256, "RANSAC hypotheses (the paper: 256); ours: minimal sets that pass the "
        "fourth-point check, opencv / pycolmap: their most RANSAC iterations.",
        check=at_least(1), paper=True,
    )  # fmt: skip
    threshold_px: float = option(
        10.0, "Inlier threshold in pixels of the network input, i.e. the image resized to "
        "the model's training height (e.g. 320x240 for the fast recipe; the paper's 10 px "
        "are at 640x480); --method sift: native pixels.",
        flag="--threshold", check=Check(lambda v: math.isfinite(v) and v > 0, "positive"),
        paper=True,
    )  # fmt: skip
    refine_rounds: int = option(
        8, "Refine / re-collect-inliers rounds after RANSAC (ours).", check=non_negative
    )
    min_inliers: int = option(
        10, "Fewer inliers than this after refinement is a frame not localized.",
        check=at_least(MIN_POINTS), cli=False,
    )  # fmt: skip
    max_sets_factor: int = option(
        8, "Ours draws at most this many times --hypotheses minimal sets while collecting "
        "the hypotheses that pass the fourth-point check.", check=at_least(1), cli=False,
    )  # fmt: skip
    confidence: float = option(
        0.9999, "RANSAC confidence: opencv and pycolmap stop early with it, and so does ours "
        "with --early-stop.", check=Check(lambda v: 0 < v < 1, "in (0, 1)"), cli=False,
    )  # fmt: skip
    early_stop: bool = option(
        True, "Stop drawing hypotheses once the best inlier ratio w so far gives "
        "(1 - w^4)^sets < 1 - confidence (ours; --no-early-stop scores all --hypotheses, as "
        "the paper does).", flag="--early-stop/--no-early-stop",
    )  # fmt: skip
    adaptive_refine: bool = option(
        True, "After refining at --threshold, refine again on the correspondences within "
        "2x the inliers' median residual (ours; not in the paper; --fixed-refine refines at "
        "--threshold only, as the paper does).", flag="--adaptive-refine/--fixed-refine",
    )  # fmt: skip

    def __post_init__(self) -> None:
        settle(self)

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass(frozen=True)
class PoseEstimate:
    """What a solver returns.

    cam_from_world: (4, 4) float64 world -> camera, or None when failed.
    inlier_mask: (N,) bool over the input correspondences (False for dropped ones).
    status: ``'ok'`` or ``'failed'``.
    reason: empty when ok, else a short kebab-case token (no spaces), e.g.
        ``too-few-valid-points``; ``detail`` says more in words.
    """

    cam_from_world: np.ndarray | None
    inlier_mask: np.ndarray
    status: str
    reason: str = ""
    num_inliers: int = 0
    detail: str = field(default="", compare=False)

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def failed(num_points: int, reason: str, detail: str = "") -> PoseEstimate:
    return PoseEstimate(None, np.zeros(num_points, bool), "failed", reason, 0, detail)


def check_intrinsics(K_33: np.ndarray) -> np.ndarray:
    """K as float64 (3, 3); a non-finite or non-positive focal length is a ConfigError."""
    K = np.asarray(K_33, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise ConfigError(f"intrinsics must be a finite 3x3 matrix, got {K.tolist()}")
    if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0.0, 0.0, 1.0]):
        raise ConfigError(f"intrinsics need fx, fy > 0 and last row 0 0 1, got {K.tolist()}")
    return K


def reprojection_errors(
    cam_from_world_44: np.ndarray, xy_N2: np.ndarray, xyz_N3: np.ndarray, K_33: np.ndarray
) -> np.ndarray:
    """(N,) float64 pixel distance between each projected point and its pixel; inf for a
    point on or behind the camera plane."""
    R, t = cam_from_world_44[:3, :3], cam_from_world_44[:3, 3]
    X, Y, Z = (xyz_N3 @ R[k] + t[k] for k in range(3))
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = X / Z, Y / Z
        du = K_33[0, 0] * x + K_33[0, 1] * y + K_33[0, 2] - xy_N2[:, 0]
        dv = K_33[1, 1] * y + K_33[1, 2] - xy_N2[:, 1]
        err = np.sqrt(du * du + dv * dv)
    return np.where(Z > 0, err, np.inf)


def reprojection_inliers(
    cam_from_world_44: np.ndarray,
    xy_N2: np.ndarray,
    xyz_N3: np.ndarray,
    K_33: np.ndarray,
    threshold_px: float,
) -> np.ndarray:
    """(N,) bool: in front of the camera and reprojected within threshold_px (float64)."""
    return reprojection_errors(cam_from_world_44, xy_N2, xyz_N3, K_33) < threshold_px


def accept_external_pose(
    cam_from_world_44: np.ndarray,
    xy_N2: np.ndarray,
    xyz_N3: np.ndarray,
    K_33: np.ndarray,
    options: SolverOptions,
    who: str,
) -> PoseEstimate:
    """A pose from another library, with inliers counted by our own test, so that every
    solver reports inliers alike; non-finite poses and too few inliers fail."""
    N = len(xy_N2)
    if not np.all(np.isfinite(cam_from_world_44)):
        return failed(N, "no-valid-hypothesis", f"{who} returned a non-finite pose")
    mask = reprojection_inliers(cam_from_world_44, xy_N2, xyz_N3, K_33, options.threshold_px)
    n_inl = int(mask.sum())
    if n_inl < options.min_inliers:
        return failed(N, "too-few-inliers", f"{n_inl} inliers (< {options.min_inliers})")
    return PoseEstimate(cam_from_world_44, mask, "ok", "", n_inl)


def _valid_input(
    xy_N2: np.ndarray, xyz_N3: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, PoseEstimate | None]:
    """Drop non-finite rows; a failed estimate when too few or all-identical points remain."""
    xy = np.asarray(xy_N2, dtype=np.float64)
    xyz = np.asarray(xyz_N3, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2 or xyz.shape != (len(xy), 3):
        raise ValueError(f"expected xy (N, 2) and xyz (N, 3), got {xy.shape} and {xyz.shape}")
    keep = np.all(np.isfinite(xy), axis=1) & np.all(np.isfinite(xyz), axis=1)
    n_keep = int(keep.sum())
    result = None
    if n_keep < MIN_POINTS:
        result = failed(
            len(xy), "too-few-valid-points", f"{n_keep} finite correspondences, need {MIN_POINTS}"
        )
    else:
        xyz_k, xy_k = (xyz, xy) if n_keep == len(xy) else (xyz[keep], xy[keep])
        extent = np.abs(xyz_k - xyz_k[0]).max()
        if extent <= 1e-9 * (1.0 + np.abs(xyz_k[0]).max()):
            result = failed(len(xy), "degenerate-points", "all 3D points coincide")
        elif np.abs(xy_k - xy_k[0]).max() <= 1e-9 * (1.0 + np.abs(xy_k[0]).max()):
            result = failed(len(xy), "degenerate-points", "all 2D points coincide")
    return xy, xyz, keep, result


def solve_pose(
    xy_N2: np.ndarray,
    xyz_N3: np.ndarray,
    K_33: np.ndarray,
    options: SolverOptions,
    rng: np.random.Generator,
    solver: str = "ours",
) -> PoseEstimate:
    """Estimate cam_from_world from pixels xy_N2 (image of K_33) and world points xyz_N3.

    Rows with NaN / inf are dropped first; the returned inlier mask covers all N
    input rows. Deterministic for a given ``rng`` state.
    """
    if solver not in _MODULES:
        raise ConfigError(f"unknown solver {solver!r}; choose one of {', '.join(SOLVERS)}")
    K = check_intrinsics(K_33)
    xy, xyz, keep, early = _valid_input(xy_N2, xyz_N3)
    if early is not None:
        return early
    module = importlib.import_module(_MODULES[solver])
    if keep.all():  # the common case: no copies
        return module.solve(xy, xyz, K, options, rng)
    est: PoseEstimate = module.solve(xy[keep], xyz[keep], K, options, rng)
    mask = np.zeros(len(xy), bool)
    mask[keep] = est.inlier_mask
    return PoseEstimate(
        est.cam_from_world, mask, est.status, est.reason, est.num_inliers, est.detail
    )
