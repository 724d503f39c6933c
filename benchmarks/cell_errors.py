"""Scene-coordinate error per output cell against depth, on training, validation and
test frames, and on training frames split into cells with and without a keypoint.

    python benchmarks/cell_errors.py RUN/checkpoint.pt SCENE.h5 --val-frames 20

Says whether a run fails to *fit* its training frames or to *generalise* to new
views: if training frames are as far off as test frames, more or faster fitting
is the lever, not regularisation. Needs a scene whose frames have depth
registered to colour (hololens-cafe, the synthetic scenes); training never sees
that depth. The validation frames are the run's own (``validation_frames`` with
the same count); "train" is every k-th other training frame (``--train-stride``).
Keypoint cells (Eq. 4's P*) are the output cells holding at least one of the
frame's co-visible keypoints (those the multi-view term and the warm start train).
Prints one line per set: cells, median error, shares within 5 / 10 / 20 cm.
"""

from __future__ import annotations

import numpy as np
import torch
from val_run import load_val_run, run_parser

from reloc_cli.data.images import load_frame_rgb
from reloc_cli.evaluation.scene_coords import true_cell_coordinates
from reloc_cli.model.inference import prepare_image
from reloc_cli.training.sampler import FrameSampler, SamplerOptions


def _errors_and_keypoint_mask(model, frame, covis, image_height):
    """Per-cell errors (N,) (NaN without depth) and a mask of keypoint cells (or None)."""
    rgb, K = prepare_image(load_frame_rgb(frame), frame.K, image_height)
    batch = torch.from_numpy(rgb).permute(2, 0, 1)[None].float().div_(255.0)
    with torch.inference_mode():
        pred_3hw = model.net(batch)[0].double().numpy()
    _, h, w = pred_3hw.shape
    err = np.linalg.norm(pred_3hw.reshape(3, -1).T - true_cell_coordinates(frame, h, w, K), axis=1)
    if covis is None:
        return err, None
    cells = np.clip(np.floor(covis.kp_xy_K2.numpy() / 8).astype(int), 0, [w - 1, h - 1])
    mask = np.zeros(h * w, bool)
    mask[cells[:, 1] * w + cells[:, 0]] = True
    return err, mask


def _line(name: str, errs: list[np.ndarray]) -> str:
    e = np.concatenate(errs)
    e = e[np.isfinite(e)]
    if len(e) == 0:
        return f"{name:22s} no cells with depth"
    shares = " ".join(f"{100 * np.mean(e < t):3.0f}%" for t in (0.05, 0.10, 0.20))
    return f"{name:22s} {len(e):7d} {100 * np.median(e):8.1f} {shares}"


def main() -> None:
    parser = run_parser(__doc__)
    parser.add_argument("--train-stride", type=int, default=5)
    args = parser.parse_args()
    run = load_val_run(args)
    model, scene, val, device = run.model, run.scene, run.val_index, run.device
    held = set(val.tolist())
    train = [int(f) for f in scene.split_indices("train") if int(f) not in held]
    sampler = FrameSampler(
        scene, SamplerOptions(image_height=model.image_height, multi=True), device,
        torch.Generator().manual_seed(0),
    )  # fmt: skip
    position = {int(f): i for i, f in enumerate(sampler.train_index)}
    covis = sampler.covis or []
    print(f"{args.checkpoint}: input height {model.image_height}")
    print(f"{'set':22s} {'cells':>7s} {'median cm':>8s} <5cm <10cm <20cm")
    all_train, with_kp, without_kp = [], [], []
    for f in train[:: args.train_stride]:
        err, mask = _errors_and_keypoint_mask(
            model, scene.frames[f], covis[position[f]], model.image_height
        )
        all_train.append(err)
        if mask is not None:
            with_kp.append(err[mask])
            without_kp.append(err[~mask])
    print(_line(f"train (1 in {args.train_stride})", all_train))
    print(_line("  keypoint cells (P*)", with_kp))
    print(_line("  other cells (P-)", without_kp))
    for name, idx in (("validation", val.tolist()), ("test", scene.split_indices("test"))):
        errs = [
            _errors_and_keypoint_mask(model, scene.frames[int(f)], None, model.image_height)[0]
            for f in idx
        ]
        print(_line(name, errs))


if __name__ == "__main__":
    main()
