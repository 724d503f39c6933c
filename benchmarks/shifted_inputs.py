"""Test-time shifted inputs on a run's validation split (never the test split).

    python benchmarks/shifted_inputs.py RUN/checkpoint.pt SCENE.h5 --val-frames 20 --seeds 3

The network predicts one scene coordinate per 8x8 block, at the block centre.
Cropping the input by (dx, dy) pixels (dx, dy < 8) moves those centres by the
same amount, so predicting on several crops of one image gives the solver
correspondences at pixels between the plain grid's centres. This script
localizes the run's validation frames (``validation_frames``: whole blocks of
consecutive training frames the run never trained on) with the plain grid,
with the four crops at offsets {0, 4}^2, and with the sixteen at {0, 2, 4, 6}^2
(each crop loses the last row and column of blocks), each with ``--seeds``
RANSAC seeds, and prints the 5cm/5° share and the medians per seed. Whether
more, partly new correspondences move the pose depends on how independent the
network's errors at neighbouring pixels are.
"""

from __future__ import annotations

import numpy as np
import torch
from val_run import load_val_run, run_parser

from reloc_cli.data.images import load_frame_rgb
from reloc_cli.grid import OUTPUT_STRIDE, cell_centres_pixels_np
from reloc_cli.model.inference import prepare_image
from reloc_cli.solver.base import SolverOptions
from reloc_cli.training.validation import solve_and_score

OFFSETS = {
    "plain": [(0, 0)],
    "offsets {0,4}^2": [(dx, dy) for dx in (0, 4) for dy in (0, 4)],
    "offsets {0,2,4,6}^2": [(dx, dy) for dx in (0, 2, 4, 6) for dy in (0, 2, 4, 6)],
}


def predict_shifted(
    net: torch.nn.Module, image_HW3: np.ndarray, dx: int, dy: int
) -> tuple[np.ndarray, np.ndarray]:
    """(pixels (N, 2), world coordinates (N, 3)) of the input cropped by (dx, dy)."""
    H, W = image_HW3.shape[:2]
    crop = image_HW3
    if dx or dy:
        crop = image_HW3[dy : dy + H - OUTPUT_STRIDE, dx : dx + W - OUTPUT_STRIDE]
    x = torch.from_numpy(np.ascontiguousarray(crop.transpose(2, 0, 1)))[None].float() / 255.0
    with torch.inference_mode():
        pred_3hw = net(x.contiguous(memory_format=torch.channels_last)).double().numpy()[0]
    xy_N2 = cell_centres_pixels_np(*pred_3hw.shape[1:]) + np.array([dx, dy], dtype=np.float64)
    return xy_N2, pred_3hw.reshape(3, -1).T


def main() -> None:
    parser = run_parser(__doc__)
    parser.add_argument("--seeds", type=int, default=3, help="RANSAC seeds per setting")
    parser.add_argument("--threshold", type=float, default=10.0, help="inlier threshold, px")
    args = parser.parse_args()
    run = load_val_run(args)
    net = run.model.net.eval()
    frames = [run.scene.frames[int(f)] for f in run.val_index]
    prepared = [prepare_image(load_frame_rgb(f), f.K, run.model.image_height) for f in frames]
    options = SolverOptions(threshold_px=args.threshold)
    print(f"{args.checkpoint}: input height {run.model.image_height}, {len(frames)} frames")
    for name, offsets in OFFSETS.items():
        per_frame = []
        for image, _ in prepared:
            parts = [predict_shifted(net, image, dx, dy) for dx, dy in offsets]
            per_frame.append(
                (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]))
            )
        cells = []
        for seed in range(args.seeds):
            res = solve_and_score(per_frame, [K for _, K in prepared], frames, options, seed)
            cells.append(
                f"{100 * res.within_5cm_5deg:4.0f}% {100 * res.median_t_m:5.1f}cm "
                f"{res.median_r_deg:4.2f}°"
            )
        print(f"{name:22s} " + " | ".join(cells), flush=True)


if __name__ == "__main__":
    main()
