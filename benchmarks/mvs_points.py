"""Dense points from the training poses by plane sweep, measured against depth.

    python benchmarks/mvs_points.py SCENE.h5 [--scale 0.5] [--out SCENE_mvs.h5]

Prototype of a lever of issue 15 (the cells without a corresponded keypoint, P-,
fit 2-3x worse than those with one): every training frame's depth from its
neighbouring training frames and the known poses (fronto-parallel plane sweep,
ZNCC over a 7x7 window, the mean of the best 3 neighbours' costs, a parabola
around the best plane), kept where at least two neighbours' depth maps agree
(1% in depth, 1 px back in this frame). Uses RGB and poses only; the registered
depth is read only to measure (never written).

Prints, for the kept pixels: share of pixels kept, median error against the
registered depth and the shares within 2 / 5 cm; the same for the triangulated
keypoints of ``prepare`` (the warm start's targets) for comparison.
With ``--out`` writes a copy of the scene whose co-visibility holds, besides
prepare's keypoints, every ``--step``-th kept pixel as a keypoint with its
dense point and its projections into the consistent neighbours as observations.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from reloc_cli.data.images import load_depth_m, load_frame_rgb
from reloc_cli.scene.data import CovisibilityTable
from reloc_cli.scene.io import load_scene, save_scene
from reloc_cli.training.validation import validation_frames

WINDOW = 7


def _box(x: torch.Tensor) -> torch.Tensor:
    """Mean over a WINDOW x WINDOW window, (N, 1, H, W) -> same shape (zero padding)."""
    p = WINDOW // 2
    x = F.avg_pool2d(x, (1, WINDOW), 1, (0, p), count_include_pad=True)
    return F.avg_pool2d(x, (WINDOW, 1), 1, (p, 0), count_include_pad=True)


def _gray(frame, scale: float) -> tuple[np.ndarray, np.ndarray]:
    rgb = load_frame_rgb(frame)
    h, w = round(frame.height * scale), round(frame.width * scale)
    g = cv2.cvtColor(cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA), cv2.COLOR_RGB2GRAY)
    sx, sy = w / frame.width, h / frame.height
    K = frame.K.astype(np.float64).copy()
    K[0, 0] *= sx
    K[1, 1] *= sy
    K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return g.astype(np.float32) / 255.0, K


def _pick_neighbours(centres: np.ndarray, axes: np.ndarray, r: int, pool: list[int], n: int):
    """Up to n frames of pool with a baseline of 4-60 cm and axes within 30 degrees."""
    d = np.linalg.norm(centres[pool] - centres[r], axis=1)
    cos = axes[pool] @ axes[r]
    ok = (d > 0.04) & (d < 0.6) & (cos > np.cos(np.radians(30)))
    cand = [(abs(d[i] - 0.2), pool[i]) for i in np.nonzero(ok)[0] if pool[i] != r]
    return [f for _, f in sorted(cand)[:n]]


def sweep(ref, nbrs, K_ref, Ks, poses, depth_range, planes: int) -> tuple[np.ndarray, np.ndarray]:
    """Depth (H, W) and best mean ZNCC (H, W) of one frame from its neighbours."""
    I = torch.from_numpy(ref)[None, None]
    H, W = ref.shape
    mI, mI2 = _box(I), _box(I * I)
    vI = (mI2 - mI * mI).clamp_min(0)
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    x = torch.stack([u.ravel(), v.ravel(), torch.ones(H * W, dtype=torch.float64)])  # (3, HW)
    rays = torch.from_numpy(np.linalg.inv(K_ref)) @ x
    lo, hi = depth_range
    inv = torch.linspace(1 / lo, 1 / hi, planes, dtype=torch.float64)
    depths = 1 / inv  # (D,)
    costs = []
    ref_from_world = poses[0]
    for img, K, nb_from_world in zip(nbrs, Ks, poses[1:]):
        T = nb_from_world @ np.linalg.inv(ref_from_world)
        A = torch.from_numpy(K @ T[:3, :3]) @ rays  # (3, HW)
        b = torch.from_numpy(K @ T[:3, 3])[:, None]
        P = depths[:, None, None] * A[None] + b[None]  # (D, 3, HW)
        z = P[:, 2]
        uu, vv = P[:, 0] / z, P[:, 1] / z
        gx = (2 * uu + 1) / W - 1
        gy = (2 * vv + 1) / H - 1
        grid = torch.stack([gx, gy], -1).float().view(planes, H, W, 2)
        J = torch.from_numpy(img)[None, None].expand(planes, 1, H, W)
        Jw = F.grid_sample(J, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
        inside = ((gx.abs() < 1) & (gy.abs() < 1) & (z > 0)).view(planes, 1, H, W).float()
        valid = _box(inside) > 0.999
        mJ, mJ2, mIJ = _box(Jw), _box(Jw * Jw), _box(I * Jw)
        vJ = (mJ2 - mJ * mJ).clamp_min(0)
        ncc = (mIJ - mI * mJ) / torch.sqrt(vI * vJ + 1e-6)
        cost = torch.where(valid, 1 - ncc, torch.full_like(ncc, 2.0))
        costs.append(cost[:, 0])
    C = torch.stack(costs)  # (N, D, H, W)
    k = min(3, len(nbrs))
    agg = torch.topk(C, k, dim=0, largest=False).values.mean(0)  # (D, H, W)
    best = agg.argmin(0)
    i = best.clamp(1, planes - 2)
    c0 = agg.gather(0, (i - 1)[None])[0]
    c1 = agg.gather(0, i[None])[0]
    c2 = agg.gather(0, (i + 1)[None])[0]
    denom = c0 - 2 * c1 + c2
    off = torch.where(denom > 1e-9, 0.5 * (c0 - c2) / denom, torch.zeros_like(denom)).clamp(-0.5, 0.5)
    inv_best = inv[i] + off.double() * (inv[1] - inv[0])
    depth = (1 / inv_best).numpy()
    score = (1 - agg.gather(0, best[None])[0]).numpy()
    edge = (best == 0) | (best == planes - 1)
    score[edge.numpy()] = -1
    textured = (vI[0, 0] > 1e-4).numpy()
    score[~textured] = -1
    return depth, score


def consistency(f, depth, K, pose_cw, nbr_list, depth_maps, Ks, poses):
    """Per pixel: the neighbours (list of (frame, u, v) arrays) whose depth agrees."""
    H, W = depth.shape
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    x = np.stack([u.ravel(), v.ravel(), np.ones(H * W)])
    X = (np.linalg.inv(K) @ x) * depth.ravel()
    Xw = np.linalg.inv(pose_cw) @ np.vstack([X, np.ones(H * W)])
    agree = []
    for n in nbr_list:
        Xn = poses[n] @ Xw
        z = Xn[2]
        p = Ks[n] @ Xn[:3]
        un, vn = p[0] / z, p[1] / z
        ui, vi = np.rint(un).astype(int), np.rint(vn).astype(int)
        ok = (z > 0) & (ui >= 0) & (ui < W) & (vi >= 0) & (vi < H)
        dn = np.full(H * W, np.nan)
        dn[ok] = depth_maps[n][vi[ok], ui[ok]]
        Xb = (np.linalg.inv(Ks[n]) @ np.stack([un, vn, np.ones(H * W)])) * dn
        Xbw = np.linalg.inv(poses[n]) @ np.vstack([Xb, np.ones(H * W)])
        Xr = pose_cw @ Xbw
        pr = K @ Xr[:3]
        ur, vr = pr[0] / pr[2], pr[1] / pr[2]
        reproj = np.hypot(ur - x[0], vr - x[1])
        rel = np.abs(Xr[2] - depth.ravel()) / depth.ravel()
        good = ok & (reproj < 1.0) & (rel < 0.01)
        agree.append((n, good, un, vn))
    return agree


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scene")
    ap.add_argument("--scale", type=float, default=0.5)
    ap.add_argument("--planes", type=int, default=128)
    ap.add_argument("--neighbours", type=int, default=6)
    ap.add_argument("--min-agree", type=int, default=2)
    ap.add_argument("--min-score", type=float, default=0.5)
    ap.add_argument("--step", type=int, default=3, help="keep every step-th pixel (at --scale) as a keypoint")
    ap.add_argument("--out")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--exclude-val", type=int, default=0, help="leave out a run's N validation frames")
    ap.add_argument("--save-depth", help="npz of the depth maps (NaN where not kept) and their K")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    scene = load_scene(args.scene)
    held = set(validation_frames(scene, args.exclude_val).tolist()) if args.exclude_val else set()
    train = [int(f) for f in scene.split_indices("train") if int(f) not in held]
    frames = scene.frames
    cw = {f: frames[f].cam_from_world for f in train}
    centres = np.array([frames[f].world_from_cam[:3, 3] for f in range(len(frames))])
    axes = np.array([frames[f].world_from_cam[:3, 2] for f in range(len(frames))])
    grays, Ks = {}, {}
    for f in train:
        grays[f], Ks[f] = _gray(frames[f], args.scale)
    t0 = time.perf_counter()
    depth_maps, scores, nbrs_of = {}, {}, {}
    for f in train:
        cov = scene.covis.frame(f)
        X = cov.point_xyz_K3.astype(np.float64)
        z = (cw[f][:3, :3] @ X.T + cw[f][:3, 3:4])[2]
        z = z[z > 0]
        rng = (max(0.1, np.percentile(z, 2) * 0.7), np.percentile(z, 98) * 1.4) if len(z) > 10 else (0.3, 10.0)
        nb = _pick_neighbours(centres, axes, f, train, args.neighbours)
        nbrs_of[f] = nb
        if len(nb) < 2:
            depth_maps[f] = np.full(grays[f].shape, np.nan)
            scores[f] = np.full(grays[f].shape, -1.0)
            continue
        d, s = sweep(grays[f], [grays[n] for n in nb], Ks[f], [Ks[n] for n in nb],
                     [cw[f]] + [cw[n] for n in nb], rng, args.planes)  # fmt: skip
        depth_maps[f], scores[f] = d, s
    print(f"sweep: {len(train)} frames in {time.perf_counter() - t0:.0f} s")
    errs, kp_errs, kept_share = [], [], []
    new_kp, new_pt, new_obs, kept_depth = {}, {}, {}, {}
    for f in train:
        d = depth_maps[f]
        H, W = d.shape
        agree = consistency(f, d, Ks[f], cw[f], nbrs_of[f], depth_maps, Ks, cw)
        count = np.sum([g for _, g, _, _ in agree], axis=0) if agree else np.zeros(H * W)
        keep = (count >= args.min_agree) & (scores[f].ravel() > args.min_score)
        kept_share.append(keep.mean())
        kept_depth[f] = np.where(keep.reshape(H, W), d, np.nan).astype(np.float32)
        # error against the registered depth at the kept pixels
        gt = load_depth_m(frames[f])
        s = gt.shape[1] / W
        v, u = np.mgrid[0:H, 0:W]
        gu = np.clip(np.rint((u + 0.5) * s - 0.5).astype(int), 0, gt.shape[1] - 1)
        gv = np.clip(np.rint((v + 0.5) * s - 0.5).astype(int), 0, gt.shape[0] - 1)
        z_gt = gt[gv, gu].ravel()
        rays = np.linalg.inv(Ks[f]) @ np.stack([u.ravel(), v.ravel(), np.ones(H * W)])
        m = keep & (z_gt > 0)
        errs.append(np.linalg.norm(rays[:, m] * (d.ravel()[m] - z_gt[m]), axis=0))
        cov = scene.covis.frame(f)
        X = cov.point_xyz_K3.astype(np.float64)
        Xc = cw[f][:3, :3] @ X.T + cw[f][:3, 3:4]
        kp = cov.keypoints_xy_K2
        zk = gt[np.clip(np.rint(kp[:, 1]).astype(int), 0, gt.shape[0] - 1), np.clip(np.rint(kp[:, 0]).astype(int), 0, gt.shape[1] - 1)]
        ok = zk > 0
        kp_errs.append(np.linalg.norm(Xc[:, ok] * (1 - zk[ok] / Xc[2, ok]), axis=0))
        if args.out:
            sel = keep & ((u.ravel() % args.step) == 0) & ((v.ravel() % args.step) == 0)
            idx = np.nonzero(sel)[0]
            Xr = rays[:, idx] * d.ravel()[idx]
            Xw = (np.linalg.inv(cw[f]) @ np.vstack([Xr, np.ones(len(idx))]))[:3].T
            fr = frames[f]
            sx = fr.width / W
            new_kp[f] = np.stack([(u.ravel()[idx] + 0.5) * sx - 0.5, (v.ravel()[idx] + 0.5) * sx - 0.5], 1)
            new_pt[f] = Xw
            obs = []
            for j in idx:
                o = [(n, (un[j] + 0.5) * sx - 0.5, (vn[j] + 0.5) * sx - 0.5) for n, g, un, vn in agree if g[j]]
                obs.append(o)
            new_obs[f] = obs
    e = np.concatenate(errs)
    k = np.concatenate(kp_errs)
    print(f"dense: kept {100 * np.mean(kept_share):.1f}% of pixels, {len(e)} with depth: median {100 * np.median(e):.1f} cm, "
          f"<2 cm {100 * np.mean(e < 0.02):.0f}%, <5 cm {100 * np.mean(e < 0.05):.0f}%")
    print(f"keypoints (prepare): {len(k)}: median {100 * np.median(k):.1f} cm, <2 cm {100 * np.mean(k < 0.02):.0f}%, <5 cm {100 * np.mean(k < 0.05):.0f}%")
    if args.save_depth:
        np.savez_compressed(
            args.save_depth, frames=np.array(train), scale=args.scale,
            depth=np.stack([kept_depth[f] for f in train]), K=np.stack([Ks[f] for f in train]),
        )  # fmt: skip
    if args.out:
        _write(scene, new_kp, new_pt, new_obs, args.out)


def _write(scene, new_kp, new_pt, new_obs, out):
    c = scene.covis
    kp_off, kp_xy, kp_pt, obs_off, obs_fr, obs_xy = [0], [], [], [0], [], []
    for f in range(len(scene.frames)):
        fc = c.frame(f)
        rows_xy, rows_pt, rows_obs = list(fc.keypoints_xy_K2), list(fc.point_xyz_K3), []
        for k in range(fc.num_keypoints):
            a, b = fc.obs_offsets_K1[k], fc.obs_offsets_K1[k + 1]
            rows_obs.append(list(zip(fc.obs_frame_M[a:b], fc.obs_xy_M2[a:b, 0], fc.obs_xy_M2[a:b, 1])))
        if f in new_kp:
            rows_xy += list(new_kp[f])
            rows_pt += list(new_pt[f])
            rows_obs += new_obs[f]
        for xy, pt, ob in zip(rows_xy, rows_pt, rows_obs):
            kp_xy.append(xy)
            kp_pt.append(pt)
            for n, x, y in ob:
                obs_fr.append(n)
                obs_xy.append((x, y))
            obs_off.append(len(obs_fr))
        kp_off.append(len(kp_xy))
    table = CovisibilityTable(
        kp_offsets_F1=np.array(kp_off, np.int64),
        kp_xy_N2=np.array(kp_xy, np.float32).reshape(-1, 2),
        kp_point_xyz_N3=np.array(kp_pt, np.float32).reshape(-1, 3),
        obs_offsets_N1=np.array(obs_off, np.int64),
        obs_frame_M=np.array(obs_fr, np.int64),
        obs_xy_M2=np.array(obs_xy, np.float32).reshape(-1, 2),
    )
    save_scene(out, dataclasses.replace(scene, covis=table))
    print(f"wrote {out}: {len(kp_xy)} keypoints ({len(c.kp_xy_N2)} before), {len(obs_fr)} observations")


if __name__ == "__main__":
    main()
