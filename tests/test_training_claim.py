"""The paper's central claim in miniature, on the analytic box room (slow tests).

From the same random start (same seed, so the same initial weights):

1. ``ang`` from scratch fits the pixel rays of the training views (predictions in
   front of the camera and within 10 px of their pixel, measured with the true
   poses), while ``rep`` from scratch does not.
2. The 3D scene coordinate error against the true geometry. Single-view losses
   leave the depth along each ray free; the paper credits the patch-based
   predictions (a patch looks alike from nearby views) with pinning it. At this
   scale (a 108K-parameter net, under a minute of CPU) ``ang`` first lets the
   depth run away (the median error rose from 2.7 m at the start to about 4 m
   in the first 1000 steps), then brings it down once the rays are fitted, to
   below the starting error. This is asserted at 160x120, where the net's
   receptive field (about 80 px) is a patch of the image rather than all of it,
   over 4000 steps. ``rep`` from scratch is not asserted here: with the same seed
   its error grew to 18.7 m on one 2-core host and fell to 2.0 m on another
   (AVX512, different rounding), so at this scale it is erratic rather than
   always failing (as at lr 1e-3, where it converged in one of two runs).
3. The multi-view term fixes depth directly: ``ang+multi`` brings the median error
   well below its starting value.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch

from helpers.box_scene import BoxScene, cell_world_points
from reloc_cli.data.images import load_rgb
from reloc_cli.training.checkpoint import load_inference_model
from reloc_cli.training.config import TrainConfig
from reloc_cli.training.loop import train
from reloc_cli.training.run_folder import RunFolder

W, H = 48, 40


@pytest.fixture(scope="module")
def wall(box_scenes: Callable[..., BoxScene]) -> BoxScene:
    # one wall seen from places up to 1 m apart: depth is observable across views
    return box_scenes(width=W, height=H, train_per_sequence=6, spread=1.0, facing=0.0)


def evaluate(box: BoxScene, run: Path, width: int = W, height: int = H) -> tuple[float, float]:
    """(valid share against the true rays, median 3D error in metres) on the training views.

    run: a run folder or a snapshot file; width x height: the images' size.
    """
    frames = [box.scene.frames[int(f)] for f in box.scene.split_indices("train")]
    images = torch.stack(
        [torch.from_numpy(load_rgb(f.image_path)).permute(2, 0, 1) for f in frames]
    )
    model = load_inference_model(run, torch.device("cpu"))
    with torch.no_grad():
        pred = model.net(images.float() / 255).double().numpy()  # (F, 3, h, w)
    truth = np.stack([cell_world_points(f, width, height) for f in frames])
    error_3d = float(np.median(np.linalg.norm(pred - truth, axis=1)))
    r, c = np.mgrid[0 : height // 8, 0 : width // 8]
    cell_px = np.stack([8 * c.ravel() + 3.5, 8 * r.ravel() + 3.5], 1)
    valid = []
    for f, frame in enumerate(frames):
        pts = pred[f].reshape(3, -1).T
        cam = pts @ frame.cam_from_world[:3, :3].T + frame.cam_from_world[:3, 3]
        z = cam[:, 2]
        px = cam[:, :2] / np.maximum(z, 1e-6)[:, None] @ frame.K[:2, :2].T + frame.K[:2, 2]
        valid.append((z > 0.1) & (np.linalg.norm(px - cell_px, axis=1) < 10.0))
    return float(np.mean(valid)), error_3d


def run(
    box: BoxScene,
    out: Path,
    loss: str,
    iterations: int,
    height: int = H,
    snapshots: int = 1,
    lr: float = 3e-4,
) -> tuple[float, float]:
    """Train; return evaluate() of the end, keeping `snapshots` evenly spaced snapshots."""
    config = TrainConfig(
        scene_path=box.path, out_dir=out, loss=loss, arch="tiny", iterations=iterations,
        image_height=height, lr=lr, batch_size=4, device="cpu", threads=2, seed=0,
        log_every=iterations // snapshots, checkpoint_every=iterations // snapshots,
        keep_checkpoints=snapshots > 1,
    )  # fmt: skip
    train(config)
    return evaluate(box, out, box.scene.frames[0].width, box.scene.frames[0].height)


def error_curve(box: BoxScene, out: Path) -> list[float]:
    """Median 3D error (m) of each kept snapshot, in training order."""
    frame = box.scene.frames[0]
    snapshots = RunFolder(out).snapshots()
    return [evaluate(box, s.path, frame.width, frame.height)[1] for s in snapshots]


@pytest.mark.slow
def test_ang_fits_the_rays_where_rep_from_scratch_does_not(wall: BoxScene, tmp_path: Path) -> None:
    start_valid, start_error = run(wall, tmp_path / "start", "ang", 1)
    ang_valid, ang_error = run(wall, tmp_path / "ang", "ang", 800)
    rep_valid, rep_error = run(wall, tmp_path / "rep", "rep", 800)
    print(f"valid share: start {start_valid:.2f}, ang {ang_valid:.2f}, rep {rep_valid:.2f}")
    print(f"median 3D error (m): start {start_error:.2f}, ang {ang_error:.2f}, rep {rep_error:.2f}")
    assert start_valid < 0.3
    assert ang_valid > 0.7
    assert rep_valid < 0.3


@pytest.mark.slow
def test_multiview_term_recovers_the_scene_coordinates(wall: BoxScene, tmp_path: Path) -> None:
    _, start_error = run(wall, tmp_path / "start", "ang+multi", 1)
    valid, error = run(wall, tmp_path / "multi", "ang+multi", 1000)
    print(f"ang+multi: valid {valid:.2f}, median 3D error {start_error:.2f} m -> {error:.2f} m")
    assert start_error > 1.5
    assert error < 0.4 * start_error
    assert valid > 0.7


@pytest.mark.slow
def test_ang_brings_the_3d_error_below_its_start(
    box_scenes: Callable[..., BoxScene], tmp_path: Path
) -> None:
    box = box_scenes(width=160, height=120, train_per_sequence=6, spread=1.0, facing=0.0)
    _, start = run(box, tmp_path / "start", "ang", 1, height=120)
    run(box, tmp_path / "ang", "ang", 4000, height=120, snapshots=4)
    ang = error_curve(box, tmp_path / "ang")
    print(f"median 3D error (m): start {start:.2f}")
    print("ang at 1000/2000/3000/4000 steps: " + ", ".join(f"{e:.2f}" for e in ang))
    # measured (2 threads): start 2.70; ang 4.09, 2.28, 1.94, 1.88 on one host and
    # 4.03, 2.24, 1.91, 1.85 (AVX512 host)
    assert ang[-1] < 0.85 * start  # below the random start's error
    assert ang[-1] < 0.5 * ang[0]  # after the early run-away, it falls
