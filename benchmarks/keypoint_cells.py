"""Test-time probe: pose from every output cell against pose from the cells at SIFT
keypoints of the query, on a run's validation frames.

    python benchmarks/keypoint_cells.py RUN/checkpoint.pt SCENE.h5 --val-frames 20

The warm start and Eq. 4 train the network hardest at keypoints (``cell_errors.py``
shows those cells nearer the truth), so solving only from them might raise the
inlier ratio. Three correspondence sets per frame, each solved by the project's
RANSAC (``solver.base.solve_pose``, thresholds from ``--thresholds``):
``all`` every cell; ``kp`` the prediction grid sampled bilinearly at each SIFT
keypoint of the query (OpenCV, up to 2000, detected on the native image); ``kpcell``
the cells holding a keypoint. Prints 5cm/5° and median errors per set.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
from val_run import load_val_run, run_parser

from reloc_cli.data.images import load_frame_rgb
from reloc_cli.geometry import pose_errors
from reloc_cli.grid import cell_centres_pixels_np
from reloc_cli.losses.multiview import sample_at_keypoints
from reloc_cli.model.inference import prepare_image
from reloc_cli.solver.base import SolverOptions, solve_pose


def main() -> None:
    parser = run_parser(__doc__)
    parser.add_argument("--thresholds", default="10,5")
    args = parser.parse_args()
    run = load_val_run(args)
    model, scene = run.model, run.scene
    sift = cv2.SIFT_create(nfeatures=2000)
    frames = [scene.frames[int(f)] for f in run.val_index]
    sets = []
    for frame in frames:
        native = load_frame_rgb(frame)
        rgb, K = prepare_image(native, frame.K, model.image_height)
        batch = torch.from_numpy(rgb).permute(2, 0, 1)[None].float().div_(255.0)
        with torch.inference_mode():
            pred = model.net(batch)[0].double()
        _, h, w = pred.shape
        xy = cell_centres_pixels_np(h, w)
        keypoints = sift.detect(cv2.cvtColor(native, cv2.COLOR_RGB2GRAY), None)
        sx, sy = K[0, 0] / frame.K[0, 0], K[1, 1] / frame.K[1, 1]
        kxy = np.array(
            [[(k.pt[0] + 0.5) * sx - 0.5, (k.pt[1] + 0.5) * sy - 0.5] for k in keypoints]
        )
        at_kp = sample_at_keypoints(pred, torch.from_numpy(kxy)).numpy()
        cells = np.unique(np.clip(np.floor(kxy / 8).astype(int), 0, [w - 1, h - 1]) @ [1, w])
        grid = pred.reshape(3, -1).T.numpy()
        sets.append(
            (frame, K, {"all": (xy, grid), "kp": (kxy, at_kp), "kpcell": (xy[cells], grid[cells])})
        )
    print(f"{args.checkpoint}: {len(frames)} validation frames")
    print("threshold_px set 5cm5deg median_cm median_deg")
    for threshold in (float(t) for t in args.thresholds.split(",")):
        for name in ("all", "kp", "kpcell"):
            errors = []
            for j, (frame, K, chosen) in enumerate(sets):
                est = solve_pose(
                    *chosen[name],
                    K,
                    SolverOptions(threshold_px=threshold),
                    np.random.default_rng([0, j]),
                )
                ok = est.ok and est.cam_from_world is not None
                errors.append(
                    pose_errors(est.cam_from_world, frame.cam_from_world)
                    if ok
                    else (np.inf, np.inf)
                )
            e = np.array(errors)
            within = 100 * np.mean((e[:, 0] <= 0.05) & (e[:, 1] <= 5.0))
            print(
                f"{threshold:g} {name} {within:.0f}% {100 * np.median(e[:, 0]):.1f} {np.median(e[:, 1]):.2f}"
            )


if __name__ == "__main__":
    main()
