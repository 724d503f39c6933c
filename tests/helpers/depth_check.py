"""Do two frames' depth images agree under their poses? The proof of a reader's conventions.

Depth of frame a is unprojected with its depth camera's K, moved to the world
with world_from_cam of a, projected into frame b with cam_from_world of b, and
its z compared with b's depth at the nearest pixel. A wrong pose direction,
axis convention or K shows as errors of decimetres instead of millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reloc_cli.data.frame import Frame
from reloc_cli.data.images import depth_intrinsics, load_depth_m
from reloc_cli.geometry import project, transform_points, unproject


@dataclass(frozen=True)
class DepthAgreement:
    """|z projected from a - depth of b| over pixels valid in both, in metres."""

    median_m: float
    p90_m: float
    count: int


def depth_agreement(a: Frame, b: Frame, stride: int = 4) -> DepthAgreement:
    """Compare a's depth, reprojected into b, with b's depth (every stride-th pixel of a)."""
    depth_a, depth_b = load_depth_m(a), load_depth_m(b)
    v, u = np.mgrid[0 : depth_a.shape[0] : stride, 0 : depth_a.shape[1] : stride]
    z_a = depth_a[v, u]
    valid = z_a > 0
    uv_a_N2 = np.stack([u[valid], v[valid]], axis=1).astype(np.float64)
    points_cam_a_N3 = unproject(depth_intrinsics(a), uv_a_N2, z_a[valid])
    points_world_N3 = transform_points(a.world_from_cam, points_cam_a_N3)
    uv_b_N2, z_b = project(depth_intrinsics(b), b.cam_from_world, points_world_N3)
    with np.errstate(invalid="ignore"):
        px = np.rint(uv_b_N2).astype(np.int64)
    h, w = depth_b.shape
    inside = (z_b > 0) & (px[:, 0] >= 0) & (px[:, 1] >= 0) & (px[:, 0] < w) & (px[:, 1] < h)
    observed = depth_b[px[inside, 1], px[inside, 0]]
    both = observed > 0
    errors = np.abs(observed[both] - z_b[inside][both])
    if len(errors) == 0:
        return DepthAgreement(float("nan"), float("nan"), 0)
    return DepthAgreement(float(np.median(errors)), float(np.percentile(errors, 90)), len(errors))
