"""Eq. 4 per output cell and in one pixel scale, checked against hand-computed losses.

The expected values are computed here from the formula of Eq. 2 written out in
numpy, not with the library's functions: a cell with 0 keypoints counts in the
single-view sum, a cell with 1 or 3 keypoints counts once (through the keypoint
nearest its centre) in the multi-view sum, and the other view's term is in the
pixels of the training input even when that view's native image is twice as large.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from reloc_cli.data.frame import Frame
from reloc_cli.grid import one_per_cell
from reloc_cli.losses.batch import MultiViewTargets, TrainBatch
from reloc_cli.losses.combined import compute_loss
from reloc_cli.losses.multiview import multiview_terms
from reloc_cli.losses.options import LossOptions
from reloc_cli.losses.terms import parse_loss_spec
from reloc_cli.scene.data import CovisibilityTable, SceneData
from reloc_cli.training.sampler import FrameSampler, SamplerOptions

F64 = torch.float64
H_CELLS, W_CELLS = 2, 3  # a 24x16 training input


def ang(point_cam: np.ndarray, pixel: np.ndarray, f: float, c: tuple[float, float]) -> float:
    """Eq. 2 by hand for a square-pixel camera: || |d| / |D| * D - d ||, d = (u-cx, v-cy, f)."""
    d = np.array([pixel[0] - c[0], pixel[1] - c[1], f])
    D = np.asarray(point_cam, float)
    return float(np.linalg.norm(np.linalg.norm(d) / np.linalg.norm(D) * D - d))


def centre(cell: int) -> np.ndarray:
    r, col = divmod(cell, W_CELLS)
    return np.array([8 * col + 3.5, 8 * r + 3.5])


F_OWN, C_OWN = 20.0, (11.5, 7.5)
K_OWN = np.array([[F_OWN, 0, C_OWN[0]], [0, F_OWN, C_OWN[1]], [0, 0, 1.0]])
F_OTHER, C_OTHER = 22.0, (12.0, 8.0)
K_OTHER = np.array([[F_OTHER, 0, C_OTHER[0]], [0, F_OTHER, C_OTHER[1]], [0, 0, 1.0]])
OTHER_FROM_WORLD = np.eye(4)
OTHER_FROM_WORLD[:3, 3] = [-0.4, 0.1, 0.2]  # own camera: world = camera frame


def predictions() -> np.ndarray:
    """(6, 3) world (= own camera) predictions, each off its own ray in its own way."""
    g = np.random.default_rng(3)
    out = []
    for cell in range(H_CELLS * W_CELLS):
        u, v = centre(cell)
        ray = np.array([(u - C_OWN[0]) / F_OWN, (v - C_OWN[1]) / F_OWN, 1.0])
        out.append(ray * (1.5 + cell * 0.3) + g.normal(0, 0.05, 3))
    return np.array(out)


# Keypoints: cell 0 none; cell 1 one (its centre); cell 2 three (one at its centre,
# listed last, two off-centre); cell 3 none; cell 4 one; cell 5 none.
KP = np.array(
    [
        centre(1),
        centre(2) + np.array([2.0, 1.0]),
        centre(4),
        centre(2) - np.array([3.0, 0.0]),
        centre(2),
    ],
    float,
)
OTHER_XY = np.array([[3.0, 4.0], [20.0, 1.0], [9.0, 14.0], [5.0, 5.0], [17.0, 6.5]])
CHOSEN = {1: 0, 2: 4, 4: 2}  # cell -> the keypoint that stands for it


def expected_terms(pred: np.ndarray) -> tuple[float, float]:
    n = H_CELLS * W_CELLS
    single = sum(ang(pred[c], centre(c), F_OWN, C_OWN) for c in range(n) if c not in CHOSEN) / n
    multi = 0.0
    for cell, k in CHOSEN.items():
        own = ang(pred[cell], KP[k], F_OWN, C_OWN)  # KP[k] is the cell's centre
        other_cam = OTHER_FROM_WORLD[:3, :3] @ pred[cell] + OTHER_FROM_WORLD[:3, 3]
        multi += own + ang(other_cam, OTHER_XY[k], F_OTHER, C_OTHER)
    return single, multi / n


def targets() -> MultiViewTargets:
    k = len(KP)
    return MultiViewTargets(
        kp_xy_K2=torch.as_tensor(KP, dtype=F64),
        other_cam_from_world_K44=torch.as_tensor(OTHER_FROM_WORLD, dtype=F64).expand(k, 4, 4),
        other_K_K33=torch.as_tensor(K_OTHER, dtype=F64).expand(k, 3, 3),
        other_xy_K2=torch.as_tensor(OTHER_XY, dtype=F64),
    )


def grid_of(pred: np.ndarray) -> torch.Tensor:
    return torch.as_tensor(pred.T.reshape(3, H_CELLS, W_CELLS).copy(), dtype=F64)


def test_one_keypoint_per_cell_nearest_its_centre() -> None:
    assert one_per_cell(torch.as_tensor(KP), H_CELLS, W_CELLS).tolist() == [0, 2, 4]


def test_eq4_counts_each_cell_once_against_a_hand_computation() -> None:
    pred = predictions()
    single, multi = multiview_terms(
        grid_of(pred), torch.as_tensor(K_OWN, dtype=F64), torch.eye(4, dtype=F64), targets()
    )
    want_single, want_multi = expected_terms(pred)
    assert abs(float(single) - want_single) < 1e-9
    assert abs(float(multi) - want_multi) < 1e-9

    # the whole loss weighs the two sums with lambda, nothing else
    batch = TrainBatch(
        image_B3HW=torch.zeros(1, 3, 8 * H_CELLS, 8 * W_CELLS, dtype=F64),
        K_B33=torch.as_tensor(K_OWN, dtype=F64)[None],
        cam_from_world_B44=torch.eye(4, dtype=F64)[None],
        multiview=[targets()],
    )
    loss, metrics = compute_loss(
        parse_loss_spec("ang+multi"), grid_of(pred)[None], batch, LossOptions(lambda_multi=60.0)
    )
    assert abs(float(loss) - (want_single + 60.0 * want_multi)) < 1e-9
    assert abs(metrics["multi"] - want_multi) < 1e-9


def test_a_second_keypoint_in_a_cell_changes_nothing() -> None:
    """Dropping the two off-centre keypoints of cell 2 leaves the loss as it was."""
    pred = grid_of(predictions())
    K, I4 = torch.as_tensor(K_OWN, dtype=F64), torch.eye(4, dtype=F64)
    full = multiview_terms(pred, K, I4, targets())
    t = targets()
    keep = torch.tensor([0, 2, 4])
    fewer = MultiViewTargets(
        t.kp_xy_K2[keep], t.other_cam_from_world_K44[keep], t.other_K_K33[keep], t.other_xy_K2[keep]
    )
    reduced = multiview_terms(pred, K, I4, fewer)
    assert torch.allclose(torch.stack(full), torch.stack(reduced), atol=1e-12)


def _write_image(path: Path, width: int, height: int) -> None:
    g = np.random.default_rng(width)
    cv2.imwrite(str(path), g.integers(0, 255, (height, width, 3), dtype=np.uint8))


def test_other_view_is_measured_in_training_pixels(tmp_path: Path) -> None:
    """Frame A (48x32 native) is trained at 24x16; its keypoints are seen in frame B,
    whose native image is 96x64 (twice A's). The sampler hands B's K and pixels at the
    training resolution, so B's term equals the hand computation in 24x16 pixels."""
    scale_b = 4.0  # B native -> training input (96 -> 24)
    K_b_native = K_OTHER.copy()
    K_b_native[:2, :2] *= scale_b
    K_b_native[:2, 2] = (K_b_native[:2, 2] + 0.5) * scale_b - 0.5
    K_a_native = K_OWN.copy()
    K_a_native[:2, :2] *= 2.0
    K_a_native[:2, 2] = (K_a_native[:2, 2] + 0.5) * 2.0 - 0.5
    world_from_b = np.linalg.inv(OTHER_FROM_WORLD)
    _write_image(tmp_path / "a.png", 48, 32)
    _write_image(tmp_path / "b.png", 96, 64)
    frames = [
        Frame("a", tmp_path / "a.png", np.eye(4), K_a_native, 48, 32, "train", "s", 0),
        Frame("b", tmp_path / "b.png", world_from_b, K_b_native, 96, 64, "train", "s", 1),
    ]
    kp_a_native = (KP + 0.5) * 2.0 - 0.5
    other_b_native = (OTHER_XY + 0.5) * scale_b - 0.5
    k = len(KP)
    covis = CovisibilityTable(
        kp_offsets_F1=np.array([0, k, k], np.int64),
        kp_xy_N2=kp_a_native.astype(np.float32),
        kp_point_xyz_N3=np.zeros((k, 3), np.float32),
        obs_offsets_N1=np.arange(k + 1, dtype=np.int64),
        obs_frame_M=np.ones(k, np.int64),
        obs_xy_M2=other_b_native.astype(np.float32),
    )
    scene = SceneData(
        "two-sizes", tmp_path, frames, np.zeros(3, np.int64), np.zeros(0, np.int64), covis
    )
    options = SamplerOptions(image_height=16, batch_size=2, max_shift=0, multi=True)
    sampler = FrameSampler(scene, options, torch.device("cpu"), torch.Generator().manual_seed(0))
    batch = sampler.sample()
    b = [i for i in range(2) if batch.multiview[i] is not None]
    assert len(b) == 1  # only frame A has keypoints
    mv = batch.multiview[b[0]]
    assert np.allclose(mv.other_K_K33[0].numpy(), K_OTHER, atol=1e-4)
    assert np.allclose(mv.kp_xy_K2.numpy(), KP, atol=1e-4)
    assert np.allclose(mv.other_xy_K2.numpy(), OTHER_XY, atol=1e-4)
    pred = predictions()
    single, multi = multiview_terms(
        grid_of(pred).float(), batch.K_B33[b[0]], batch.cam_from_world_B44[b[0]], mv
    )
    want_single, want_multi = expected_terms(pred)
    assert abs(float(single) - want_single) < 1e-4 * max(1.0, want_single)
    assert abs(float(multi) - want_multi) < 1e-4 * max(1.0, want_multi)
