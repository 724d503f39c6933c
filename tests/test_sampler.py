"""The sampler: shifts, crops and K stay consistent; multi/photo targets are geometric truth."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from helpers.box_scene import BoxScene
from reloc_cli.errors import ConfigError
from reloc_cli.geometry import project, scale_intrinsics
from reloc_cli.grid import input_size as training_size
from reloc_cli.scene.data import CovisibilityTable
from reloc_cli.training.sampler import FrameSampler, SamplerOptions

BOX_OPTIONS = {"width": 80, "height": 60, "train_per_sequence": 4}  # the box fixture's room


def make(box: BoxScene, seed: int = 0, **options: object) -> FrameSampler:
    opts = SamplerOptions(**{"image_height": 48, "multi": True, "photo": True, **options})  # type: ignore[arg-type]
    return FrameSampler(box.scene, opts, torch.device("cpu"), torch.Generator().manual_seed(seed))


def frame_of(box: BoxScene, cam_from_world_44: torch.Tensor) -> int:
    for f in box.scene.split_indices("train"):
        if np.allclose(
            box.scene.frames[int(f)].cam_from_world, cam_from_world_44.numpy(), atol=1e-5
        ):
            return int(f)
    raise AssertionError("sample matches no training frame")


def test_training_size_keeps_aspect_in_multiples_of_8() -> None:
    assert training_size(640, 480, 480) == (640, 480)
    assert training_size(640, 480, 240) == (320, 240)
    assert training_size(1920, 1080, 480) == (856, 480)  # 853.3 -> nearest multiple of 8


def test_images_resized_and_K_scaled(box: BoxScene) -> None:
    s = make(box)
    assert (s.width, s.height) == (64, 48)
    assert (
        s.images_F3HW.shape == (len(s.train_index), 3, 48, 64)
        and s.images_F3HW.dtype == torch.uint8
    )
    frame = box.scene.frames[int(s.train_index[0])]
    expected = scale_intrinsics(frame.K, 64 / 80, 48 / 60)
    assert np.allclose(s.K_F33[0].numpy(), expected, atol=1e-5)


def test_shift_moves_content_and_principal_point(box: BoxScene) -> None:
    s = make(box, max_shift=8)
    seen_shift = False
    for _ in range(6):
        batch = s.sample()
        f = frame_of(box, batch.cam_from_world_B44[0])
        i = int(np.flatnonzero(s.train_index == f)[0])
        dx = float(batch.K_B33[0, 0, 2] - s.K_F33[i, 0, 2])
        dy = float(batch.K_B33[0, 1, 2] - s.K_F33[i, 1, 2])
        assert dx == round(dx) and dy == round(dy) and abs(dx) <= 8 and abs(dy) <= 8
        dx, dy = int(dx), int(dy)
        seen_shift |= (dx, dy) != (0, 0)
        original = s.images_F3HW[i].float() / 255
        shifted = batch.image_B3HW[0]
        H, W = 48, 64
        # content at (u, v) moved to (u + dx, v + dy); the uncovered border is black
        src = original[:, max(0, -dy) : H - max(0, dy), max(0, -dx) : W - max(0, dx)]
        dst = shifted[:, max(0, dy) : H + min(0, dy), max(0, dx) : W + min(0, dx)]
        assert torch.equal(src, dst)
    assert seen_shift


def _check_keypoints(
    box: BoxScene, s: FrameSampler, batch_index: int, batch: object, size: tuple[int, int]
) -> None:
    f = frame_of(box, batch.cam_from_world_B44[batch_index])  # type: ignore[attr-defined]
    mv = batch.multiview[batch_index]  # type: ignore[attr-defined]
    assert mv is not None and len(mv.kp_xy_K2) > 0
    K = batch.K_B33[batch_index].double().numpy()  # type: ignore[attr-defined]
    cov = box.scene.covis.frame(f)
    pix, _ = project(K, box.scene.frames[f].cam_from_world, cov.point_xyz_K3.astype(np.float64))
    w, h = size

    def within(margin: float) -> np.ndarray:
        x, y = pix[:, 0], pix[:, 1]
        return (
            (x >= -0.5 + margin)
            & (x < w - 0.5 - margin)
            & (y >= -0.5 + margin)
            & (y < h - 0.5 - margin)
        )

    # the keypoints are the points' projections with the sample's K (so the K is
    # right), and all of those inside the sample (up to float rounding at the edge)
    kp = mv.kp_xy_K2.numpy()
    dist = np.linalg.norm(kp[:, None] - pix[None], axis=2)
    assert dist.min(axis=1).max() < 2e-3
    assert within(1e-3).sum() <= len(kp) <= within(-1e-3).sum()
    inside = np.flatnonzero(within(-1e-3))[dist[:, within(-1e-3)].argmin(axis=1)]
    # the other view's pixel is the point's projection in that view (native K)
    other_pix, z = project(
        mv.other_K_K33[0].double().numpy(),
        mv.other_cam_from_world_K44[0].double().numpy(),
        cov.point_xyz_K3[inside][:1].astype(np.float64),
    )
    assert z[0] > 0 and np.allclose(other_pix[0], mv.other_xy_K2[0].numpy(), atol=2e-3)


def test_multiview_targets_are_consistent(box: BoxScene) -> None:
    s = make(box, max_shift=8, batch_size=2)
    for _ in range(3):
        batch = s.sample()
        for b in range(2):
            _check_keypoints(box, s, b, batch, (64, 48))


def test_crops_adjust_K_and_keypoints(box: BoxScene) -> None:
    s = make(box, max_shift=4, batch_size=2, crop_size=(32, 24), crops_per_frame=3)
    batch = s.sample()
    assert batch.image_B3HW.shape == (6, 3, 24, 32)
    assert batch.photometric is not None and batch.photometric.image_B3hw.shape == (6, 3, 3, 4)
    assert batch.photometric.neighbour_image_B3hw.shape == (6, 3, 3, 4)
    for b in range(6):
        if batch.multiview[b] is not None:  # a small crop may hold no keypoint
            _check_keypoints(box, s, b, batch, (32, 24))


@pytest.mark.parametrize("stride", [8, 2])
def test_photometric_neighbour_geometry(box: BoxScene, stride: int) -> None:
    for crop in (None, (32, 24)):
        s = make(box, crop_size=crop, photo_stride=stride)
        batch = s.sample()
        ph = batch.photometric
        assert ph is not None
        f = frame_of(box, batch.cam_from_world_B44[0])
        n = frame_of(box, ph.neighbour_cam_from_world_B44[0])
        assert n in box.scene.neighbours(f)
        pool = torch.nn.functional.avg_pool2d
        # pooling the sample by the stride is what image_B3hw holds
        assert torch.allclose(ph.image_B3hw, pool(batch.image_B3HW, stride))
        # the neighbour's K at the pooled size maps a world point where the pooled image has it
        pts = box.scene.covis.frame(n).point_xyz_K3[:20].astype(np.float64)
        cam = box.scene.frames[n].cam_from_world
        native, _ = project(box.scene.frames[n].K, cam, pts)
        small, _ = project(ph.neighbour_K_B33[0].double().numpy(), cam, pts)
        full = (native + 0.5) * np.array([64 / 80, 48 / 60]) - 0.5  # to 64x48
        i = int(np.flatnonzero(s.train_index == n)[0])
        if crop is not None:
            window = (
                s.K_F33[i, :2, 2].double().numpy()
                - (ph.neighbour_K_B33[0, :2, 2].double().numpy() + 0.5) * stride
                + 0.5
            )
            full = full - window  # the crop's origin
            x0, y0 = (round(float(v)) for v in window)
            crop_img = s.images_F3HW[i, :, y0 : y0 + 24, x0 : x0 + 32].float() / 255
            expected = pool(crop_img[None], stride)[0]
        else:
            expected = pool(s.images_F3HW[i].float()[None] / 255, stride)[0]
        # ... and the neighbour image is that window of the neighbour, pooled
        assert torch.allclose(ph.neighbour_image_B3hw[0], expected, atol=1e-6)
        assert np.allclose(small, (full + 0.5) / stride - 0.5, atol=1e-3)


def test_epochs_cover_every_frame_once(box: BoxScene) -> None:
    s = make(box, max_shift=0, multi=False, photo=False)
    seen = [frame_of(box, s.sample().cam_from_world_B44[0]) for _ in range(len(s.train_index))]
    assert sorted(seen) == sorted(int(f) for f in s.train_index)


def test_seeded_and_resumable(box: BoxScene) -> None:
    a, b = make(box, seed=3, batch_size=2), make(box, seed=3, batch_size=2)
    for _ in range(3):
        x, y = a.sample(), b.sample()
        assert torch.equal(x.image_B3HW, y.image_B3HW) and torch.equal(x.K_B33, y.K_B33)
    state = a.state_dict()
    expected = [a.sample() for _ in range(5)]
    c = make(box, seed=99, batch_size=2)
    c.load_state_dict(state)
    for e in expected:
        got = c.sample()
        assert torch.equal(got.image_B3HW, e.image_B3HW)
        assert torch.equal(got.multiview[0].other_xy_K2, e.multiview[0].other_xy_K2)
        assert torch.equal(got.photometric.neighbour_image_B3hw, e.photometric.neighbour_image_B3hw)
    other = make(box, seed=4, batch_size=2).sample()
    assert not torch.equal(other.K_B33, expected[0].K_B33) or not torch.equal(
        other.image_B3HW, expected[0].image_B3HW
    )


def test_observations_in_test_frames_are_dropped(box: BoxScene) -> None:
    scene = box.scene
    test_f = int(scene.split_indices("test")[0])
    cov = scene.covis
    # relabel every observation as coming from a test frame: nothing may be left
    poisoned = dataclasses.replace(cov, obs_frame_M=np.full_like(cov.obs_frame_M, test_f))
    s = FrameSampler(
        dataclasses.replace(scene, covis=poisoned),
        SamplerOptions(image_height=48, multi=True),
        torch.device("cpu"),
        torch.Generator().manual_seed(0),
    )
    assert all(c is None for c in s.covis)
    assert s.sample().multiview == [None]


def test_photo_without_neighbours_is_a_config_error(box: BoxScene) -> None:
    scene = dataclasses.replace(
        box.scene,
        neighbour_offsets_F1=np.zeros(len(box.scene.frames) + 1, np.int64),
        neighbour_index=np.zeros(0, np.int64),
        covis=CovisibilityTable.empty(len(box.scene.frames)),
    )
    with pytest.raises(ConfigError, match="neighbours"):
        FrameSampler(
            scene,
            SamplerOptions(image_height=48, photo=True),
            torch.device("cpu"),
            torch.Generator(),
        )


def test_crop_larger_than_image_is_a_config_error(box: BoxScene) -> None:
    with pytest.raises(ConfigError, match="crop"):
        make(box, crop_size=(128, 48))


def test_unreadable_image_names_the_file(box: BoxScene, tmp_path: Path) -> None:
    from reloc_cli.errors import InputError

    frames = list(box.scene.frames)
    broken = tmp_path / "broken.png"
    broken.write_bytes(b"not a png")
    frames[0] = dataclasses.replace(frames[0], image_path=broken)
    with pytest.raises(InputError, match=r"broken\.png"):
        FrameSampler(
            dataclasses.replace(box.scene, frames=frames),
            SamplerOptions(image_height=48),
            torch.device("cpu"),
            torch.Generator(),
        )


def test_frames_of_another_aspect_are_a_config_error(box: BoxScene) -> None:
    frames = list(box.scene.frames)
    f = int(box.scene.split_indices("train")[1])
    frames[f] = dataclasses.replace(frames[f], width=60, height=60)
    with pytest.raises(ConfigError, match="aspect"):
        FrameSampler(
            dataclasses.replace(box.scene, frames=frames),
            SamplerOptions(image_height=48),
            torch.device("cpu"),
            torch.Generator(),
        )


def _frame_and_roll(box: BoxScene, cam_from_world_44: torch.Tensor) -> tuple[int, float]:
    """The training frame an augmented sample comes from, and its roll in degrees: the
    sample's cam_from_world is R_z times the frame's."""
    cam = cam_from_world_44.double().numpy()
    for f in box.scene.split_indices("train"):
        rel = cam @ box.scene.frames[int(f)].world_from_cam
        R = rel[:3, :3]
        if np.allclose(rel[:3, 3], 0, atol=1e-4) and np.allclose(R[2], [0, 0, 1], atol=1e-5):
            return int(f), float(np.degrees(np.arctan2(R[1, 0], R[0, 0])))
    raise AssertionError("sample matches no training frame up to a roll")


def test_augmented_samples_are_views_of_a_zoomed_and_rolled_camera(box: BoxScene) -> None:
    """Scale and rotation augmentation: the sample's K and pose project the keypoints'
    points onto its keypoints, and its pixels hold the frame's content along the rays
    of that camera."""
    s = make(box, batch_size=2, crop_size=(32, 24), augment_scale=1.5, augment_rotation=30.0)
    assert s.augments and not make(box).augments
    zooms, rolls = [], []
    for _ in range(8):
        batch = s.sample()
        for b in range(2):
            f, roll = _frame_and_roll(box, batch.cam_from_world_B44[b])
            i = int(np.flatnonzero(s.train_index == f)[0])
            K_b = batch.K_B33[b].double().numpy()
            K_f = s.K_F33[i].double().numpy()
            zooms.append(K_b[0, 0] / K_f[0, 0])
            rolls.append(roll)
            mv = batch.multiview[b]
            if mv is not None:
                cam = batch.cam_from_world_B44[b].double().numpy()
                pix, _ = project(K_b, cam, mv.point_world_K3.double().numpy())
                assert np.allclose(pix, mv.kp_xy_K2.numpy(), atol=2e-3)
            # content: sample pixel q shows the frame's pixel K_f R_z^T K_b^-1 q
            th = np.radians(roll)
            Rz = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
            qy, qx = np.mgrid[0:24, 0:32]
            q = np.stack((qx.ravel(), qy.ravel(), np.ones(qx.size)), 1).astype(np.float64)
            p = q @ (K_f @ Rz.T @ np.linalg.inv(K_b)).T
            inner = (p[:, 0] > 9) & (p[:, 0] < 64 - 10) & (p[:, 1] > 9) & (p[:, 1] < 48 - 10)
            frame = s.images_F3HW[i].double()
            x0, y0 = np.floor(p[inner, 0]).astype(int), np.floor(p[inner, 1]).astype(int)
            ax = torch.as_tensor(p[inner, 0] - x0)
            ay = torch.as_tensor(p[inner, 1] - y0)
            expected = (
                frame[:, y0, x0] * (1 - ax) * (1 - ay)
                + frame[:, y0, x0 + 1] * ax * (1 - ay)
                + frame[:, y0 + 1, x0] * (1 - ax) * ay
                + frame[:, y0 + 1, x0 + 1] * ax * ay
            )
            got = batch.image_B3HW[b].double().reshape(3, -1)[:, inner] * 255
            assert inner.sum() > 100
            assert (got - expected).abs().max() < 1.0 + 1e-6
    assert 1 / 1.5 - 1e-6 <= min(zooms) < 0.95 and 1.05 < max(zooms) <= 1.5 + 1e-6
    assert -30 - 1e-6 <= min(rolls) < -5 and 5 < max(rolls) <= 30 + 1e-6
