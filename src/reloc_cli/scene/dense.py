"""Dense depth of the training frames from their images and poses (plane sweep).

`prepare` computes it (stage ``dense``) so that `localize` can refine a pose by
aligning the query to nearby training frames (``localization.photometric``). It
uses the training images and poses only: no depth sensor, no model.

For each training frame r (grey image at ``scale`` of its native size, K scaled
with the integer-pixel-centre convention):

1. Neighbours: up to ``neighbours`` other training frames whose camera centre is
   1.7-25% of the frame's median point depth away (4-60 cm at 2.4 m) and whose
   optical axis is within 30 degrees, the baselines nearest 8.3% (20 cm) first.
2. Planes: ``planes`` fronto-parallel planes, uniform in inverse depth between 0.7x
   the 2nd and 1.4x the 98th percentile of the camera depths of the frame's
   triangulated points (``covis``); a frame without 10 such points is skipped.
3. Cost: for each plane and neighbour, the neighbour warped into r (bilinear) and
   compared by ZNCC over a 7x7 window; the cost of a plane is the mean of the best 3
   neighbours' (1 - ZNCC) (occlusion-robust), 2 where a window leaves the neighbour.
4. Depth: the best plane, refined by a parabola in inverse depth; score 1 - cost.
5. Kept where the score exceeds 0.5, the window is textured, the best plane is not
   the first or last, and at least two neighbours' depth maps agree: the pixel
   projected into the neighbour and back lands within 1 px with a depth within 1%.

Depth maps are float32 metres along the camera z axis, NaN where not kept; frames
whose images differ in size from the first swept frame's are left out (one map
size per scene file).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
import torch.nn.functional as F

from reloc_cli.data.frame import Frame
from reloc_cli.data.images import gray_at
from reloc_cli.scene.data import CovisibilityTable, DenseDepth
from reloc_cli.scene.options import DenseOptions

WINDOW = 7
MIN_SCORE = 0.5
MIN_AGREE = 2
DEPTH_AGREEMENT = 0.01  # relative
REPROJECTION_AGREEMENT_PX = 1.0
# neighbour baselines as a share of the frame's median point depth (4 cm, 60 cm and
# 20 cm at hololens-cafe's 2.4 m), optical axes within 30 degrees
BASELINE_MIN, BASELINE_MAX, BASELINE_BEST = 0.017, 0.25, 0.083
MAX_AXIS_ANGLE_DEG = 30.0


def _box(x_N1HW: torch.Tensor) -> torch.Tensor:
    """Mean over a WINDOW x WINDOW window (zero padding), same shape."""
    p = WINDOW // 2
    x_N1HW = F.avg_pool2d(x_N1HW, (1, WINDOW), 1, (0, p))
    return F.avg_pool2d(x_N1HW, (WINDOW, 1), 1, (p, 0))


def sweep(
    ref_HW: np.ndarray,
    K_ref: np.ndarray,
    ref_cam_from_world: np.ndarray,
    others: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
    depth_range: tuple[float, float],
    planes: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Depth (H, W) and score (H, W; -1 where unusable) of one frame.

    others: (grey (H', W'), K (3, 3), cam_from_world (4, 4)) of each neighbour.
    """
    H, W = ref_HW.shape
    ref_11HW = torch.from_numpy(ref_HW)[None, None]
    mean_I = _box(ref_11HW)
    var_I = (_box(ref_11HW * ref_11HW) - mean_I * mean_I).clamp_min(0)
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    pix_3N = np.stack([u.ravel(), v.ravel(), np.ones(H * W)])
    rays_3N = np.linalg.inv(K_ref) @ pix_3N
    inv_D = np.linspace(1 / depth_range[0], 1 / depth_range[1], planes)
    depth_D = torch.from_numpy(1 / inv_D)
    world_from_ref = np.linalg.inv(ref_cam_from_world)
    costs = []
    for img, K, cam_from_world in others:
        Hn, Wn = img.shape
        T = cam_from_world @ world_from_ref
        A_3N = torch.from_numpy(K @ T[:3, :3] @ rays_3N)
        b_3 = torch.from_numpy(K @ T[:3, 3])
        P_D3N = depth_D[:, None, None] * A_3N[None] + b_3[None, :, None]
        z_DN = P_D3N[:, 2]
        safe = torch.where(z_DN > 1e-6, z_DN, torch.ones_like(z_DN))
        gx = (2 * P_D3N[:, 0] / safe + 1) / Wn - 1
        gy = (2 * P_D3N[:, 1] / safe + 1) / Hn - 1
        grid = torch.stack([gx, gy], -1).float().view(planes, H, W, 2)
        J = torch.from_numpy(img)[None, None].expand(planes, 1, Hn, Wn)
        warped = F.grid_sample(J, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
        inside = ((gx.abs() < 1) & (gy.abs() < 1) & (z_DN > 1e-6)).view(planes, 1, H, W)
        valid = _box(inside.float()) > 0.999
        mean_J = _box(warped)
        var_J = (_box(warped * warped) - mean_J * mean_J).clamp_min(0)
        ncc = (_box(ref_11HW * warped) - mean_I * mean_J) / torch.sqrt(var_I * var_J + 1e-6)
        costs.append(torch.where(valid, 1 - ncc, torch.full_like(ncc, 2.0))[:, 0])
    C_NDHW = torch.stack(costs)
    agg_DHW = torch.topk(C_NDHW, min(3, len(others)), dim=0, largest=False).values.mean(0)
    best_HW = agg_DHW.argmin(0)
    i = best_HW.clamp(1, planes - 2)
    c0, c1, c2 = (agg_DHW.gather(0, (i + k)[None])[0] for k in (-1, 0, 1))
    denom = c0 - 2 * c1 + c2
    offset = torch.where(denom > 1e-9, 0.5 * (c0 - c2) / denom, torch.zeros_like(denom))
    inv_best = torch.from_numpy(inv_D)[i] + offset.clamp(-0.5, 0.5).double() * (inv_D[1] - inv_D[0])
    score = (1 - agg_DHW.gather(0, best_HW[None])[0]).numpy().astype(np.float64)
    score[((best_HW == 0) | (best_HW == planes - 1)).numpy()] = -1
    score[(var_I[0, 0] <= 1e-4).numpy()] = -1
    return (1 / inv_best).numpy().astype(np.float32), score


def agreeing_views(
    depth_HW: np.ndarray,
    K: np.ndarray,
    cam_from_world: np.ndarray,
    others: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
) -> np.ndarray:
    """(H, W) count of other depth maps that agree with this one (step 5).

    others: (depth (H', W'), K (3, 3), cam_from_world (4, 4)) of each neighbour.
    """
    H, W = depth_HW.shape
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    pix_3N = np.stack([u.ravel(), v.ravel(), np.ones(H * W)])
    d_N = depth_HW.ravel().astype(np.float64)
    X_world = _to_world(cam_from_world, (np.linalg.inv(K) @ pix_3N) * d_N)
    count = np.zeros(H * W, np.int64)
    for depth_n, K_n, cw_n in others:
        Hn, Wn = depth_n.shape
        Xn = cw_n[:3, :3] @ X_world + cw_n[:3, 3:4]
        z = Xn[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            p = K_n @ Xn
            un, vn = p[0] / z, p[1] / z
            ui, vi = np.rint(un), np.rint(vn)
            ok = (z > 0) & (ui >= 0) & (ui < Wn) & (vi >= 0) & (vi < Hn)
            d_back = np.full(H * W, np.nan)
            d_back[ok] = depth_n[vi[ok].astype(int), ui[ok].astype(int)]
            X_back = (np.linalg.inv(K_n) @ np.stack([un, vn, np.ones(H * W)])) * d_back
            Xr = cam_from_world[:3, :3] @ _to_world(cw_n, X_back) + cam_from_world[:3, 3:4]
            pr = K @ Xr
            reproj = np.hypot(pr[0] / pr[2] - pix_3N[0], pr[1] / pr[2] - pix_3N[1])
            rel = np.abs(Xr[2] - d_N) / d_N
            count += ok & (reproj < REPROJECTION_AGREEMENT_PX) & (rel < DEPTH_AGREEMENT)
    return count.reshape(H, W)


def _to_world(cam_from_world: np.ndarray, X_cam_3N: np.ndarray) -> np.ndarray:
    R, t = cam_from_world[:3, :3], cam_from_world[:3, 3:4]
    return R.T @ (X_cam_3N - t)


def _pick_neighbours(
    world_from_cam_A44: np.ndarray, r: int, pool: list[int], n: int, depth_m: float
) -> list[int]:
    centres = world_from_cam_A44[pool, :3, 3]
    axes = world_from_cam_A44[pool, :3, 2]
    d = np.linalg.norm(centres - world_from_cam_A44[r, :3, 3], axis=1) / depth_m
    cos = axes @ world_from_cam_A44[r, :3, 2]
    ok = (d > BASELINE_MIN) & (d < BASELINE_MAX) & (cos > np.cos(np.radians(MAX_AXIS_ANGLE_DEG)))
    ranked = sorted((abs(d[i] - BASELINE_BEST), pool[i]) for i in np.nonzero(ok)[0] if pool[i] != r)
    return [f for _, f in ranked[:n]]


def _depth_range(frame: Frame, points_K3: np.ndarray) -> tuple[float, float, float] | None:
    """(near, far, median) camera depth for the sweep, from the frame's points."""
    cw = frame.cam_from_world
    z = (points_K3.astype(np.float64) @ cw[:3, :3].T + cw[:3, 3])[:, 2]
    z = z[z > 0]
    if len(z) < 10:
        return None
    near, far = max(0.05, 0.7 * float(np.percentile(z, 2))), 1.4 * float(np.percentile(z, 98))
    return near, far, float(np.median(z))


def dense_depth(
    frames: list[Frame],
    covis: CovisibilityTable,
    train: list[int],
    options: DenseOptions = DenseOptions(),
    progress: Callable[[int, int], None] | None = None,
) -> DenseDepth:
    """Depth maps of the frames ``train`` (indices into ``frames``), from each other.

    progress(done, total) is called once per sweep and once per consistency check.
    """
    total = 2 * len(train)
    grays = {f: gray_at(frames[f], options.scale) for f in train}
    poses = np.stack([fr.cam_from_world for fr in frames])
    world_from_cam = np.stack([fr.world_from_cam for fr in frames])
    depth, score, nbrs = {}, {}, {}
    for n, f in enumerate(train):
        rng = _depth_range(frames[f], covis.frame(f).point_xyz_K3)
        nbrs[f] = []
        if rng is not None:
            nbrs[f] = _pick_neighbours(world_from_cam, f, train, options.neighbours, rng[2])
        if rng is not None and len(nbrs[f]) >= MIN_AGREE:
            others = [(grays[m][0], grays[m][1], poses[m]) for m in nbrs[f]]
            depth[f], score[f] = sweep(
                grays[f][0], grays[f][1], poses[f], others, rng[:2], options.planes
            )
        if progress is not None:
            progress(n + 1, total)
    kept_frames, maps, Ks = [], [], []
    shape = next((d.shape for d in depth.values()), None)
    for n, f in enumerate(train):
        if f in depth and depth[f].shape == shape:  # one map size per file
            others = [(depth[m], grays[m][1], poses[m]) for m in nbrs[f] if m in depth]
            agree = agreeing_views(depth[f], grays[f][1], poses[f], others)
            keep = (agree >= MIN_AGREE) & (score[f] > MIN_SCORE)
            kept_frames.append(f)
            maps.append(np.where(keep, depth[f], np.nan).astype(np.float32))
            Ks.append(grays[f][1])
        if progress is not None:
            progress(len(train) + n + 1, total)
    if not maps:
        h, w = grays[train[0]][0].shape if train else (0, 0)
        return DenseDepth(np.zeros(0, np.int64), np.zeros((0, h, w), np.float32),
                          np.zeros((0, 3, 3)), options.scale)  # fmt: skip
    return DenseDepth(np.array(kept_frames, np.int64), np.stack(maps), np.stack(Ks), options.scale)
