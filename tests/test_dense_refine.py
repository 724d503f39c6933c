"""prepare's dense depth (scene.dense) and localize's photometric refinement on a
synthetic scene with exact depth: three training loops of 16 frames, so that every
training frame has neighbours a few centimetres to decimetres away."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from reloc_cli.data.images import load_depth_m
from reloc_cli.scene.io import load_scene
from reloc_cli.scene.options import PrepareConfig
from reloc_cli.scene.prepare import prepare_scene
from reloc_cli.synth.config import SynthConfig
from reloc_cli.synth.writer import render_dataset


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth") / "room"
    config = SynthConfig(
        width=320, height=240, frames_per_sequence=16, train_sequences=3, test_sequences=1, seed=3
    )
    render_dataset(root, config)
    out = tmp_path_factory.mktemp("prepared") / "scene.h5"
    prep = PrepareConfig(dataset=root, out=out, neighbours=3)
    return prep, prepare_scene(prep), load_scene(out)


def _depth_at(frame, xy_K2: np.ndarray) -> np.ndarray:
    depth = load_depth_m(frame)
    uv = np.rint(xy_K2).astype(int)
    return depth[uv[:, 1], uv[:, 0]]


def test_dense_depth_lies_on_the_true_surfaces(prepared):
    """prepare's plane sweep (scene.dense), from the training images and poses alone,
    against the renderer's exact depth."""
    _, summary, scene = prepared
    dense = scene.dense
    assert dense is not None
    assert sorted(dense.frames_F.tolist()) == scene.split_indices("train").tolist()
    assert summary.counts["dense_frames"] == len(dense.frames_F)
    assert 0.05 < dense.kept_share < 1.0
    rel = []
    for p, f in enumerate(dense.frames_F):
        frame = scene.frames[int(f)]
        depth = dense.depth_FHW[p]
        vv, uu = np.nonzero(np.isfinite(depth))
        s = frame.width / depth.shape[1]
        native = np.stack([(uu + 0.5) * s - 0.5, (vv + 0.5) * s - 0.5], 1)
        z_true = _depth_at(frame, native)
        ok = z_true > 0
        rel.append(np.abs(depth[vv, uu][ok] - z_true[ok]) / z_true[ok])
    rel = np.concatenate(rel)
    assert np.median(rel) < 0.01, f"median relative depth error {100 * np.median(rel):.2f}%"
    assert np.mean(rel < 0.03) > 0.8


def _perturbed(cam_from_world: np.ndarray, dt_m: np.ndarray, turn_deg: float) -> np.ndarray:
    R, _ = cv2.Rodrigues(np.radians(turn_deg) * np.array([[0.3], [1.0], [0.2]]) / 1.063)
    T = cam_from_world.copy()
    T[:3, :3] = R @ T[:3, :3]
    T[:3, 3] = R @ T[:3, 3] + dt_m
    return T


def test_photometric_refinement_recovers_a_perturbed_test_pose(prepared):
    """localization.photometric: from a pose 6 cm and 2 degrees off, alignment to the
    nearby training frames' dense depth lands within 1 cm and 0.3 degrees on at least
    3 of 4 test frames, and never further than it started; a pose pushed 2 m off is
    left as it was (RANSAC's pose stands)."""
    from reloc_cli.data.images import load_frame_rgb
    from reloc_cli.geometry import pose_errors
    from reloc_cli.localization.photometric import PhotometricRefiner

    _, _, scene = prepared
    refiner = PhotometricRefiner(scene.frames, scene.dense)
    errors = []
    for f in scene.split_indices("test")[::2]:
        frame = scene.frames[int(f)]
        rgb = load_frame_rgb(frame)
        start = _perturbed(frame.cam_from_world, np.array([0.04, -0.03, 0.03]), 2.0)
        t0, r0 = pose_errors(start, frame.cam_from_world)
        assert t0 > 0.05
        out = refiner.refine_frame_image(rgb, frame.K, start)
        t, r = pose_errors(out.cam_from_world, frame.cam_from_world)
        if not out.refined:  # kept as it was
            assert np.allclose(out.cam_from_world, start)
        else:
            assert t < t0 and r < r0
        errors.append((t, r) if out.refined else (np.inf, np.inf))
        far_start = _perturbed(frame.cam_from_world, np.array([2.0, 0, 0]), 0)
        far = refiner.refine_frame_image(rgb, frame.K, far_start)
        assert not far.refined, far
        assert np.allclose(far.cam_from_world, far_start)
    t, r = np.array(errors).T
    close = (t < 0.01) & (r < 0.3)
    assert close.mean() >= 0.75, errors


def test_pyramid_levels_keep_the_coarsest_level_32_pixels_wide():
    from reloc_cli.localization.photometric import pyramid_levels

    assert [pyramid_levels(w) for w in (20, 63, 64, 160, 270, 320, 960)] == [1, 1, 2, 3, 4, 4, 5]
    assert pyramid_levels(270, levels=2) == 2


def test_a_second_round_refines_from_the_first_rounds_pose(prepared):
    """localization.photometric step 5: two rounds give what one round from the first
    round's pose gives, counted from T0; a round that is not kept keeps the last
    kept pose."""
    from reloc_cli.data.images import load_frame_rgb
    from reloc_cli.geometry import pose_errors
    from reloc_cli.localization.photometric import PhotometricRefiner, RefineOptions

    _, _, scene = prepared
    one = PhotometricRefiner(scene.frames, scene.dense, RefineOptions(rounds=1))
    two = PhotometricRefiner(scene.frames, scene.dense, RefineOptions(rounds=2))
    frame = scene.frames[int(scene.split_indices("test")[0])]
    rgb = load_frame_rgb(frame)
    start = _perturbed(frame.cam_from_world, np.array([0.04, -0.03, 0.03]), 2.0)
    first = one.refine_frame_image(rgb, frame.K, start)
    assert first.refined and first.rounds == 1, first
    again = one.refine_frame_image(rgb, frame.K, first.cam_from_world)
    both = two.refine_frame_image(rgb, frame.K, start)
    assert both.refined
    if again.refined:
        assert both.rounds == 2
        np.testing.assert_allclose(both.cam_from_world, again.cam_from_world, atol=1e-12)
    else:
        assert both.rounds == 1
        np.testing.assert_allclose(both.cam_from_world, first.cam_from_world, atol=1e-12)
    moved, turned = pose_errors(both.cam_from_world, start)
    assert (both.moved_m, both.turned_deg) == pytest.approx((moved, turned))
    assert pose_errors(both.cam_from_world, frame.cam_from_world)[0] < 0.02


def test_the_move_limit_holds_for_the_rounds_together(prepared, monkeypatch):
    """Rounds that each move 0.3 m: the second would end 0.6 m from T0, past the
    0.5 m limit, so it is not kept and the first round's pose stands."""
    from reloc_cli.localization.photometric import PhotometricRefiner, RefineOptions

    _, _, scene = prepared
    refiner = PhotometricRefiner(scene.frames, scene.dense, RefineOptions(rounds=3))

    def shifted(pyramid, K, T):
        out = T.copy()
        out[0, 3] += 0.3
        return out, ""

    monkeypatch.setattr(refiner, "_round", shifted)
    T0 = scene.frames[int(scene.split_indices("test")[0])].cam_from_world
    out = refiner.refine(np.zeros((120, 160), np.float32), np.eye(3), T0)
    assert out.refined and out.rounds == 1
    assert out.moved_m == pytest.approx(0.3)
    np.testing.assert_allclose(out.cam_from_world[0, 3], T0[0, 3] + 0.3)


def test_localize_refines_with_the_scene_that_has_dense_depth(prepared, tmp_path):
    """localize's choice of references: --scene by default, --references for loose
    images, none with --no-photometric; a references file without dense depth is a
    one-line error naming it."""
    from reloc_cli.errors import InputError
    from reloc_cli.localization.localize import LocalizeConfig, photometric_refiner

    config, _, _ = prepared
    scene_path = Path(config.out)
    on = photometric_refiner(LocalizeConfig(model=None, out=tmp_path / "p.txt", scene=scene_path))
    assert on is not None and len(on.dense.frames_F) > 0
    off = LocalizeConfig(model=None, out=tmp_path / "p.txt", scene=scene_path, photometric=False)
    assert photometric_refiner(off) is None
    loose = LocalizeConfig(model=None, out=tmp_path / "p.txt", references=scene_path)
    assert photometric_refiner(loose) is not None
    bare = tmp_path / "bare.h5"
    prepare_scene(
        PrepareConfig(
            dataset=config.dataset, out=bare, neighbours=3, workdir=config.resolved_workdir,
            dense=False,
        )
    )  # fmt: skip
    assert (
        photometric_refiner(LocalizeConfig(model=None, out=tmp_path / "p.txt", scene=bare)) is None
    )
    with pytest.raises(InputError) as info:
        photometric_refiner(LocalizeConfig(model=None, out=tmp_path / "p.txt", references=bare))
    assert str(bare) in str(info.value) and "\n" not in str(info.value)
