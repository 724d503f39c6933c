"""The photometric refinement on a run's validation frames: 5cm/5° before and after it.

    python benchmarks/mvs_points.py SCENE.h5 --exclude-val 20 --save-depth depth.npz
    python benchmarks/photo_refine.py RUN/checkpoint.pt SCENE.h5 depth.npz --val-frames 20

Each frame is localized as `reloc localize` does it (network, RANSAC, adaptive
refinement), then refined by ``localization.photometric`` (the alignment to nearby
training frames that `localize` runs), with the dense depth of a file written by
``mvs_points.py`` (the same plane sweep as prepare's, here with the run's
validation frames left out, so that they are neither references nor neighbours).

Prints the 5cm/5° share and medians before and after, on the validation frames
(or ``--split test``; the depth file must then be made without ``--exclude-val``).
"""

from __future__ import annotations

import time
from collections import Counter

import numpy as np
import torch
from val_run import load_val_run, run_parser

from reloc_cli.data.images import load_frame_rgb
from reloc_cli.geometry import pose_errors
from reloc_cli.grid import cell_centres_pixels_np
from reloc_cli.localization.photometric import PhotometricRefiner, RefineOptions
from reloc_cli.model.inference import prepare_image
from reloc_cli.scene.data import DenseDepth
from reloc_cli.solver.base import SolverOptions, solve_pose


def main() -> None:
    parser = run_parser(__doc__)
    parser.add_argument("depth", help="npz of benchmarks/mvs_points.py --save-depth")
    parser.add_argument("--split", default="val", choices=["val", "test"])
    parser.add_argument("--max-move", type=float, default=RefineOptions().max_move_m)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    run = load_val_run(args)
    scene, model = run.scene, run.model
    dz = np.load(args.depth)
    dense = DenseDepth(dz["frames"].astype(np.int64), dz["depth"], dz["K"], float(dz["scale"]))
    if args.split == "val" and set(run.val_index.tolist()) & set(dense.frames_F.tolist()):
        parser.error("the depth file holds validation frames: make it with --exclude-val")
    refiner = PhotometricRefiner(scene.frames, dense, RefineOptions(max_move_m=args.max_move))
    idx = run.val_index if args.split == "val" else scene.split_indices("test")
    before, after, reasons = [], [], Counter()
    t0 = time.perf_counter()
    for i, f in enumerate(idx):
        fr = scene.frames[int(f)]
        rgb = load_frame_rgb(fr)
        img, K_net = prepare_image(rgb, fr.K, model.image_height)
        with torch.inference_mode():
            x = torch.from_numpy(img).permute(2, 0, 1)[None].float().div(255.0)
            pred = model.net(x)[0].double().numpy()
        xy = cell_centres_pixels_np(*pred.shape[1:])
        rng = np.random.default_rng([args.seed, i])
        est = solve_pose(xy, pred.reshape(3, -1).T, K_net, SolverOptions(), rng)
        if not est.ok:
            before.append((np.inf, np.inf))
            after.append((np.inf, np.inf))
            continue
        out = refiner.refine_frame_image(rgb, fr.K, est.cam_from_world)
        reasons[out.reason or "refined"] += 1
        before.append(pose_errors(est.cam_from_world, fr.cam_from_world))
        after.append(pose_errors(out.cam_from_world, fr.cam_from_world))
        b, a = before[-1], after[-1]
        print(f"{fr.name}: {100 * b[0]:6.1f} cm {b[1]:5.2f}° -> {100 * a[0]:6.1f} cm {a[1]:5.2f}°"
              f"  {out.reason or 'refined'}")  # fmt: skip
    for name, e in (("RANSAC", before), ("refined", after)):
        e = np.array(e)
        within = np.mean((e[:, 0] <= 0.05) & (e[:, 1] <= 5))
        tight = np.mean((e[:, 0] <= 0.02) & (e[:, 1] <= 2))
        print(f"{name:8s} {100 * within:5.1f}% within 5cm/5°, median {100 * np.median(e[:, 0]):.1f} cm"
              f" / {np.median(e[:, 1]):.2f}°, within 2cm/2° {100 * tight:.0f}%")  # fmt: skip
    print(f"{len(idx)} frames in {time.perf_counter() - t0:.0f} s; {dict(reasons)}")


if __name__ == "__main__":
    main()
