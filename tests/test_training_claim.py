"""The paper's central claim in miniature, on the analytic box room (slow tests).

From the same random start (same seed, so the same initial weights):

1. ``ang`` from scratch fits the pixel rays of the training views (predictions in
   front of the camera and within 10 px of their pixel, measured with the true
   poses), while ``rep`` from scratch does not.
2. The 3D scene coordinate error against the true geometry: single-view losses
   leave the depth along each ray free, and at this scale (a 108K-parameter net,
   about a minute of CPU) ``ang`` alone lets it run away before several views pin
   it (also seen in ../shared/docs/FIELD-NOTES.md: the median error of an ``ang``
   run peaked at tens to hundreds of metres before falling). The multi-view term
   fixes depth: ``ang+multi`` brings the median error well below its starting
   value. The single-view runs' 3D errors are printed, not asserted.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from reloc_cli.data.images import load_rgb
from reloc_cli.training.checkpoint import load_inference_model
from reloc_cli.training.config import TrainConfig
from reloc_cli.training.loop import train
from test_training_scene import BoxScene, build_box_scene, cell_world_points

W, H = 48, 40


@pytest.fixture(scope="module")
def wall(tmp_path_factory: pytest.TempPathFactory) -> BoxScene:
    # one wall seen from places up to 1 m apart: depth is observable across views
    folder = tmp_path_factory.mktemp("wall")
    return build_box_scene(folder, width=W, height=H, train_per_sequence=6, spread=1.0, facing=0.0)


def evaluate(box: BoxScene, run: Path) -> tuple[float, float]:
    """(valid share against the true rays, median 3D error in metres) on the training views."""
    frames = [box.scene.frames[int(f)] for f in box.scene.split_indices("train")]
    images = torch.stack(
        [torch.from_numpy(load_rgb(f.image_path)).permute(2, 0, 1) for f in frames]
    )
    model = load_inference_model(run, torch.device("cpu"))
    with torch.no_grad():
        pred = model.net(images.float() / 255).double().numpy()  # (F, 3, h, w)
    truth = np.stack([cell_world_points(f, W, H) for f in frames])
    error_3d = float(np.median(np.linalg.norm(pred - truth, axis=1)))
    r, c = np.mgrid[0 : H // 8, 0 : W // 8]
    cell_px = np.stack([8 * c.ravel() + 3.5, 8 * r.ravel() + 3.5], 1)
    valid = []
    for f, frame in enumerate(frames):
        pts = pred[f].reshape(3, -1).T
        cam = pts @ frame.cam_from_world[:3, :3].T + frame.cam_from_world[:3, 3]
        z = cam[:, 2]
        px = cam[:, :2] / np.maximum(z, 1e-6)[:, None] @ frame.K[:2, :2].T + frame.K[:2, 2]
        valid.append((z > 0.1) & (np.linalg.norm(px - cell_px, axis=1) < 10.0))
    return float(np.mean(valid)), error_3d


def run(box: BoxScene, out: Path, loss: str, iterations: int) -> tuple[float, float]:
    config = TrainConfig(
        scene_path=box.path, out_dir=out, loss=loss, arch="tiny", iterations=iterations,
        image_height=H, lr=3e-4, batch_size=4, device="cpu", threads=2, seed=0,
        log_every=iterations, checkpoint_every=iterations,
    )  # fmt: skip
    train(config, progress=False)
    return evaluate(box, out)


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
