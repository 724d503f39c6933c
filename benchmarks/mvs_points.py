"""prepare's dense depth (the plane sweep) against the registered depth, saved for photo_refine.py.

``scene.dense`` sweeps planes through the training images and poses alone.

    python benchmarks/mvs_points.py SCENE.h5 --exclude-val 20 --save-depth depth.npz \
        [--planes 64 --neighbours 6 --scale 0.5]

``--exclude-val N`` leaves a run's N validation frames out (``validation_frames``):
they are then neither swept nor anyone's neighbour, so photo_refine.py can refine
them against the other training frames only. Prints the seconds, the share of
pixels kept, and the error of the kept depths against the registered depth
(which nothing in reloc reads for training or localizing), beside that of the
triangulated keypoints of ``prepare`` for comparison.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from reloc_cli.data.images import load_depth_m
from reloc_cli.scene.dense import dense_depth
from reloc_cli.scene.io import load_scene
from reloc_cli.scene.options import DenseOptions
from reloc_cli.training.validation import validation_frames


def _along_ray_errors(frame, depth_HW, K):
    """|depth - registered depth| along each kept pixel's ray, metres."""
    gt = load_depth_m(frame)
    vv, uu = np.nonzero(np.isfinite(depth_HW))
    s = gt.shape[1] / depth_HW.shape[1]
    gu = np.clip(np.rint((uu + 0.5) * s - 0.5).astype(int), 0, gt.shape[1] - 1)
    gv = np.clip(np.rint((vv + 0.5) * s - 0.5).astype(int), 0, gt.shape[0] - 1)
    z_gt = gt[gv, gu]
    ok = z_gt > 0
    rays = np.linalg.inv(K) @ np.stack([uu[ok], vv[ok], np.ones(ok.sum())])
    return np.linalg.norm(rays * (depth_HW[vv[ok], uu[ok]] - z_gt[ok]), axis=0)


def _keypoint_errors(frame, cov):
    gt = load_depth_m(frame)
    cw = frame.cam_from_world
    Xc = cw[:3, :3] @ cov.point_xyz_K3.astype(np.float64).T + cw[:3, 3:4]
    kp = np.rint(cov.keypoints_xy_K2).astype(int)
    z = gt[np.clip(kp[:, 1], 0, gt.shape[0] - 1), np.clip(kp[:, 0], 0, gt.shape[1] - 1)]
    ok = z > 0
    return np.linalg.norm(Xc[:, ok] * (1 - z[ok] / Xc[2, ok]), axis=0)


def _line(name, e):
    return (f"{name}: {len(e)} points, median {100 * np.median(e):.1f} cm, "
            f"<2 cm {100 * np.mean(e < 0.02):.0f}%, <5 cm {100 * np.mean(e < 0.05):.0f}%")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("scene")
    ap.add_argument("--scale", type=float, default=DenseOptions().scale)
    ap.add_argument("--planes", type=int, default=DenseOptions().planes)
    ap.add_argument("--neighbours", type=int, default=DenseOptions().neighbours)
    ap.add_argument("--exclude-val", type=int, default=0)
    ap.add_argument("--save-depth")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    scene = load_scene(args.scene)
    held = set(validation_frames(scene, args.exclude_val).tolist()) if args.exclude_val else set()
    train = [int(f) for f in scene.split_indices("train") if int(f) not in held]
    options = DenseOptions(scale=args.scale, planes=args.planes, neighbours=args.neighbours)
    t0 = time.perf_counter()
    dense = dense_depth(scene.frames, scene.covis, train, options)
    print(f"{options}: {len(dense.frames_F)} of {len(train)} frames in {time.perf_counter() - t0:.0f} s, "
          f"kept {100 * dense.kept_share:.1f}% of pixels")  # fmt: skip
    if all(scene.frames[f].depth_path is not None for f in train):
        dense_e = [_along_ray_errors(scene.frames[int(f)], dense.depth_FHW[p], dense.K_F33[p])
                   for p, f in enumerate(dense.frames_F)]  # fmt: skip
        kp_e = [_keypoint_errors(scene.frames[f], scene.covis.frame(f)) for f in train]
        print(_line("dense depth", np.concatenate(dense_e)))
        print(_line("keypoints (prepare)", np.concatenate(kp_e)))
    if args.save_depth:
        np.savez_compressed(args.save_depth, frames=dense.frames_F, depth=dense.depth_FHW,
                            K=dense.K_F33, scale=dense.scale)  # fmt: skip


if __name__ == "__main__":
    main()
