"""Single-view losses on camera-frame predictions: Eq. 1 (rep), Eq. 2-3 (ang), and
DSAC++'s constant-depth initialisation, then either DSAC++'s clamped reprojection
error (the default of rep+init) or DSAC*'s handling of invalid predictions.

Shapes: points are (..., 3) camera-frame coordinates in metres (OpenCV axes),
target pixels (..., 2) in the convention of docs/conventions.md, K (..., 3, 3)
broadcastable against the points' leading dimensions, e.g. (3, 3) for all points,
(N, 3, 3) per point, or (B, 1, 3, 3) for (B, N, 3) points. Every loss returns
one value per point (...,); reductions are the caller's (``combined.py``).
Skew (K[0, 1]) is supported throughout. docs/losses.md maps each equation here.
"""

from __future__ import annotations

import torch
from torch import Tensor


def transform_points(a_from_b_44: Tensor, points_b_N3: Tensor) -> Tensor:
    """Apply (..., 4, 4) rigid transforms to (..., N, 3) points."""
    return points_b_N3 @ a_from_b_44[..., :3, :3].transpose(-1, -2) + a_from_b_44[..., None, :3, 3]


def _intrinsics(K: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """fx, fy, skew, cx, cy, each of shape K.shape[:-2]."""
    return K[..., 0, 0], K[..., 1, 1], K[..., 0, 1], K[..., 0, 2], K[..., 1, 2]


def project_pixels(pred_cam_N3: Tensor, K: Tensor) -> Tensor:
    """Pinhole projection (..., 3) -> (..., 2). Points with z <= 0 land on the mirrored ray."""
    fx, fy, s, cx, cy = _intrinsics(K)
    X, Y, Z = pred_cam_N3.unbind(-1)
    u = (fx * X + s * Y) / Z + cx
    v = fy * Y / Z + cy
    return torch.stack((u, v), dim=-1)


def reprojection_loss(pred_cam_N3: Tensor, target_xy_N2: Tensor, K: Tensor) -> Tensor:
    """Eq. 1: pixel distance || C h^-1 y - p || per point, (...,).

    Deliberately unguarded: a point behind the camera on the pixel ray's mirror
    projects onto the target and scores 0 (the paper's Fig. 2), and the loss and
    its gradient blow up as z -> 0.
    """
    return torch.linalg.vector_norm(project_pixels(pred_cam_N3, K) - target_xy_N2, dim=-1)


def angle_loss(pred_cam_N3: Tensor, target_xy_N2: Tensor, K: Tensor, eps: float = 1e-6) -> Tensor:
    """Eq. 2 with Eq. 3's scaling: || (|d| / |D|) D - d || per point, (...,), in pixels.

    Computed in the frame of an equivalent camera with square pixels: with
    f = sqrt(fx fy) and A = [[fx/f, s/f, 0], [0, fy/f, 0], [0, 0, 1]], the prediction
    D = A X_cam and the target ray d = (u - cx, v - cy, f) (which is f K'^-1 p for
    K' = [[f, 0, cx], [0, f, cy], [0, 0, 1]], and K' A = K). D projects with K' to
    exactly the pixel X_cam projects to with K, so the loss is zero iff the
    prediction lies on the pixel's ray in front of the camera, and for fx = fy,
    s = 0 it is the paper's formula unchanged.

    Near the ground truth it equals the reprojection error to first order for
    displacements tangential to the principal point and cos(phi) times it for
    radial ones, phi being the ray's angle to the optical axis (the sphere of
    radius |d| and the image plane are tangent only on the axis): within 1% for
    phi < 8 degrees. |D| is clamped to at least ``eps`` (metres), so D = 0 stays finite
    without biasing the loss anywhere else; the gradient's norm
    is at most |d| ||A|| / |D|, so it stays finite and bounded as z -> 0.
    """
    fx, fy, s, cx, cy = _intrinsics(K)
    f = torch.sqrt(fx * fy)
    X, Y, Z = pred_cam_N3.unbind(-1)
    D = torch.stack(((fx * X + s * Y) / f, fy * Y / f, Z), dim=-1)
    u, v = target_xy_N2.unbind(-1)
    du, dv, df = torch.broadcast_tensors(u - cx, v - cy, f)
    d = torch.stack((du, dv, df), dim=-1)
    d_norm = torch.linalg.vector_norm(d, dim=-1, keepdim=True)
    D_norm = torch.linalg.vector_norm(D, dim=-1, keepdim=True)
    return torch.linalg.vector_norm(d_norm / D_norm.clamp(min=eps) * D - d, dim=-1)


def pixel_rays(xy_N2: Tensor, K: Tensor) -> Tensor:
    """K^-1 [u v 1]^T per pixel: camera-frame ray directions with z = 1, (..., 3)."""
    fx, fy, s, cx, cy = _intrinsics(K)
    u, v = xy_N2.unbind(-1)
    y = (v - cy) / fy
    x = (u - cx - s * y) / fx
    x, y = torch.broadcast_tensors(x, y)
    return torch.stack((x, y, torch.ones_like(x)), dim=-1)


def constant_depth_targets(
    xy_N2: Tensor, K: Tensor, world_from_cam_44: Tensor | None, depth: float
) -> Tensor:
    """DSAC++'s initialisation targets: the point on each pixel's ray at z = ``depth``.

    "Constant distance d from the camera plane" (the paper, Section 3), so the
    camera-frame z is ``depth`` for every pixel. Returned in world coordinates
    when ``world_from_cam_44`` (..., 4, 4) is given, else in camera coordinates.
    """
    targets_cam = pixel_rays(xy_N2, K) * depth
    if world_from_cam_44 is None:
        return targets_cam
    return transform_points(world_from_cam_44, targets_cam)


def init_loss(pred_N3: Tensor, target_N3: Tensor) -> Tensor:
    """DSAC++'s initialisation loss: Euclidean distance (not squared) per point, (...,).

    LessMore's "MyL1Criterion" is the mean of these distances; either both
    arguments are in camera or both in world coordinates (distances agree).
    """
    return torch.linalg.vector_norm(pred_N3 - target_N3, dim=-1)


def with_proxy_depth(
    per_point: Tensor,
    pred_cam_N3: Tensor,
    target_xy_N2: Tensor,
    K: Tensor,
    proxy_depth: float,
    min_depth: float = 0.1,
    bound: float = 50.0,
) -> Tensor:
    """Replace the loss of invalid predictions by a pull to a proxy point (not in the paper).

    Invalid: camera z below ``max(min_depth, proxy_depth / bound)`` or beyond
    ``bound * proxy_depth`` (a prediction behind the camera, or one that ran
    along its ray out of the band of depths the scene can have; the default factor 50
    only catches a runaway, a factor of 2-3 is a depth prior from the scene). Such a
    point scores ``(f / proxy_depth) * ||X_cam - ray * proxy_depth||_1``, its L1 distance
    in metres to the point at depth ``proxy_depth`` on its pixel's ray, in pixels at that
    depth (f = sqrt(fx fy)), so the pull weighs like the reprojection terms around it.
    This is DSAC*'s handling of invalid predictions with a scene depth instead of a
    constant; ``proxy_depth`` comes from the scene (the median depth of `prepare`'s points).
    """
    z = pred_cam_N3[..., 2]
    lowest = max(min_depth, proxy_depth / bound)
    invalid = (z < lowest) | (z > bound * proxy_depth)
    target = pixel_rays(target_xy_N2, K) * proxy_depth
    f = torch.sqrt(K[..., 0, 0] * K[..., 1, 1])
    pull = (pred_cam_N3 - target).abs().sum(-1) * (f / proxy_depth)
    return torch.where(invalid, pull, per_point)


DSACPP_MAX_PX = 100.0
"""DSAC++'s CNN_OBJ_MAXINPUT: reprojection errors are clamped at 100 px (LessMore cnn.h)."""
DSACPP_GRAD_CLAMP = 500.0
"""DSAC++ clamps each element of d(error)/d(scene coordinate) at 0.5 after dividing by
1000 (its hyperparameters were tuned for millimetres): 500 px per metre."""


class _ClampGrad(torch.autograd.Function):
    """Identity forward; the backward clamps each gradient element to [-bound, bound]."""

    @staticmethod
    def forward(ctx, x: Tensor, bound: float) -> Tensor:  # type: ignore[override]
        ctx.bound = bound
        return x.view_as(x)

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor, None]:  # type: ignore[override]
        return grad.clamp(-ctx.bound, ctx.bound), None


def clamp_gradient(x: Tensor, bound: float) -> Tensor:
    """``x`` unchanged, with its gradient clamped element-wise at ``bound`` (DSAC++)."""
    return _ClampGrad.apply(x, bound)


def dsacpp_reprojection_loss(
    pred_cam_N3: Tensor, target_xy_N2: Tensor, K: Tensor, max_px: float = DSACPP_MAX_PX
) -> Tensor:
    """rep+init's second phase as DSAC++ (LessMore ``train_repro``) computes it, (...,).

    The reprojection error min(err, 100 px): beyond 100 px a prediction adds a constant
    and no gradient. There is no test for points behind the camera (they project
    through the mirrored ray, as Eq. 1 does); a camera z within 1e-8 m of 0 is moved
    to 1e-8 m (DSAC++ returns a zero gradient there). DSAC++'s element-wise gradient
    clamp (``DSACPP_GRAD_CLAMP``) is applied by ``compute_loss`` on the scene
    coordinates (``clamp_gradient``), since it acts on d(error)/d(coordinate).
    """
    z = pred_cam_N3[..., 2]
    tiny = 1e-8
    safe_z = torch.where(z.abs() < tiny, torch.full_like(z, tiny), z)
    cam = torch.cat((pred_cam_N3[..., :2], safe_z[..., None]), dim=-1)
    return reprojection_loss(cam, target_xy_N2, K).clamp(max=max_px)


def dsac_reprojection_loss(
    pred_cam_N3: Tensor,
    target_xy_N2: Tensor,
    K: Tensor,
    target_depth: float = 3.0,
    min_depth: float = 0.1,
    max_depth: float = 1000.0,
    max_reprojection_px: float = 1000.0,
    soft_clamp_px: float | None = 100.0,
) -> tuple[Tensor, Tensor]:
    """rep+init's second phase: reprojection error with DSAC*'s invalid handling.

    A prediction is invalid when its camera z < ``min_depth`` or > ``max_depth``,
    or its reprojection error (z clamped to ``min_depth``) exceeds
    ``max_reprojection_px``. Valid ones score their reprojection error, robust
    square root beyond ``soft_clamp_px`` (sqrt(c e), as DSAC* does; None: plain);
    invalid ones score the L1 distance (metres) to their constant-depth target at
    ``target_depth``, which pulls them back in front of the camera.
    Returns (loss (...,), valid (...,) bool).
    """
    z = pred_cam_N3[..., 2]
    clamped = torch.cat((pred_cam_N3[..., :2], z.clamp(min=min_depth)[..., None]), dim=-1)
    err = reprojection_loss(clamped, target_xy_N2, K)
    valid = (z >= min_depth) & (z <= max_depth) & (err <= max_reprojection_px)
    if soft_clamp_px is not None:
        # clamp inside the sqrt so that the unused branch never has an infinite gradient
        robust = torch.sqrt(soft_clamp_px * err.clamp(min=soft_clamp_px))
        err = torch.where(err > soft_clamp_px, robust, err)
    targets = constant_depth_targets(target_xy_N2, K, None, target_depth)
    l1 = (pred_cam_N3 - targets).abs().sum(dim=-1)
    return torch.where(valid, err, l1), valid
