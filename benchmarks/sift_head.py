"""A fixed, hand-made encoder with a learned head: upright SIFT descriptors -> MLP -> scene coordinates.

    python benchmarks/sift_head.py holo.h5 --val-frames 20 --steps 2000

The lever of issue 15 "a feature buffer over all training frames with a small head
trained on random pixels, as ACE does", with an encoder that needs no training:
OpenCV SIFT descriptors computed upright (angle 0) at three fixed patch sizes (the
image resized so each is a 12 px SIFT patch), RootSIFT-normalised and concatenated
(384 numbers per point). A buffer of every keypoint of the training frames (minus
the validation blocks) with the point `prepare` triangulated for it is built once;
an MLP (4 hidden layers) is trained on random rows of it with the L1 distance to
those points: the warm start's supervision (sparse SfM points, not in the paper),
here the only term. Validation and test frames are then localized with the
project's solver, from the head's coordinates at (a) SIFT keypoints detected in the
query (COLMAP-like threshold) and (b) a grid of every 8th pixel.

Prints the buffer size, seconds per stage, and per split and query-point kind the
share within 5cm/5°, median errors and failures. Writes nothing.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from reloc_cli.data.images import load_frame_rgb
from reloc_cli.scene.io import load_scene
from reloc_cli.solver.base import SolverOptions
from reloc_cli.training.validation import solve_and_score, validation_frames

SIFT_PATCH_PX = 12.0


def describe(
    sift: cv2.SIFT, gray_HW: np.ndarray, xy_N2: np.ndarray, sizes: list[float]
) -> np.ndarray:
    """Upright RootSIFT at each pixel xy and each patch size: (N, 128 * len(sizes)) float32."""
    parts = []
    for size in sizes:
        f = SIFT_PATCH_PX / size
        img = (
            gray_HW
            if f == 1
            else cv2.resize(gray_HW, None, fx=f, fy=f, interpolation=cv2.INTER_AREA)
        )
        # pixel centres: x_small = (x + 0.5) f - 0.5
        kps = [cv2.KeyPoint(float((x + 0.5) * f - 0.5), float((y + 0.5) * f - 0.5), SIFT_PATCH_PX, 0.0)
               for x, y in xy_N2]  # fmt: skip
        _, d = sift.compute(img, kps)
        if d is None or len(d) != len(kps):
            raise RuntimeError("OpenCV dropped keypoints near the border")
        d = d / (np.abs(d).sum(1, keepdims=True) + 1e-6)
        parts.append(np.sqrt(d))
    return np.concatenate(parts, 1).astype(np.float32)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("scene", type=Path)
    parser.add_argument("--val-frames", type=int, default=20)
    parser.add_argument("--sizes", default="12,24,48", help="SIFT patch sizes in native pixels")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--width", type=int, default=512)
    parser.add_argument("--batch", type=int, default=2048)
    parser.add_argument("--lr", type=float, default=3e-3, help="one-cycle peak (AdamW)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    sizes = [float(s) for s in args.sizes.split(",")]
    scene = load_scene(args.scene)
    val = validation_frames(scene, args.val_frames).tolist()
    train = [f for f in scene.split_indices("train").tolist() if f not in set(val)]
    test = scene.split_indices("test").tolist()
    sift = cv2.SIFT_create()

    def gray(f: int) -> np.ndarray:
        return cv2.cvtColor(load_frame_rgb(scene.frames[f]), cv2.COLOR_RGB2GRAY)

    t0 = time.perf_counter()
    feats, points = [], []
    for f in train:
        covis = scene.covis.frame(f)
        if covis.num_keypoints:
            feats.append(describe(sift, gray(f), covis.keypoints_xy_K2, sizes))
            points.append(covis.point_xyz_K3)
    X_ND = torch.from_numpy(np.concatenate(feats))
    Y_N3 = torch.from_numpy(np.concatenate(points)).float()
    t_buffer = time.perf_counter() - t0
    print(
        f"buffer: {len(X_ND)} keypoints of {len(train)} training frames, {X_ND.shape[1]} numbers each, {t_buffer:.0f} s"
    )

    gen = torch.Generator().manual_seed(args.seed)
    torch.manual_seed(args.seed)  # nn.Linear's own initialisation
    offset_3 = Y_N3.mean(0)
    w = args.width
    layers: list[torch.nn.Module] = []
    for i, o in [(X_ND.shape[1], w), (w, w), (w, w), (w, w)]:
        layers += [torch.nn.Linear(i, o), torch.nn.ReLU()]
    head = torch.nn.Sequential(*layers, torch.nn.Linear(w, 3))
    opt = torch.optim.AdamW(head.parameters(), lr=args.lr / 10)
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt, args.lr, total_steps=args.steps, pct_start=0.05
    )
    t0 = time.perf_counter()
    for step in range(args.steps):
        rows = torch.randint(0, len(X_ND), (args.batch,), generator=gen)
        loss = (head(X_ND[rows]) + offset_3 - Y_N3[rows]).norm(dim=1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if step % 500 == 0 or step == args.steps - 1:
            print(f"step {step}: mean distance to the points {100 * loss.item():.1f} cm")
    t_head = time.perf_counter() - t0
    print(f"head: {args.steps} steps of {args.batch} rows, {t_head:.0f} s")

    detector = cv2.SIFT_create(contrastThreshold=0.02)
    print("split       at         frames  5cm/5deg  median_cm  median_deg  failed")
    for split, frames in (("validation", val), ("test", test)):
        for where in ("keypoints", "grid"):
            corr, Ks = [], []
            for f in frames:
                g = gray(f)
                if where == "grid":
                    ys, xs = np.mgrid[3.5 : g.shape[0] : 8, 3.5 : g.shape[1] : 8]
                    xy = np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float32)
                else:
                    xy = np.array([k.pt for k in detector.detect(g, None)], np.float32)
                with torch.no_grad():
                    xyz = head(torch.from_numpy(describe(sift, g, xy, sizes))) + offset_3
                corr.append((xy.astype(np.float64), xyz.numpy().astype(np.float64)))
                Ks.append(scene.frames[f].K)
            res = solve_and_score(
                corr, Ks, [scene.frames[f] for f in frames], SolverOptions(), args.seed
            )
            print(
                f"{split:<11} {where:<10} {res.frames:>6} {100 * res.within_5cm_5deg:>8.0f}% "
                f"{100 * res.median_t_m:>10.1f} {res.median_r_deg:>11.2f} {res.failed:>7}"
            )


if __name__ == "__main__":
    main()
