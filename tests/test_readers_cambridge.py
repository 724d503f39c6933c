"""Cambridge Landmarks reader on a synthetic fixture (no real sample exists)."""

from __future__ import annotations

import numpy as np
import pytest

from helpers.datasets import make_cambridge
from reloc_cli.data.images import load_frame_rgb, load_rgb
from reloc_cli.data.options import ReaderOptions
from reloc_cli.data.read import detect_format, read_dataset
from reloc_cli.geometry import project, transform_points


def test_round_trip_of_poses_and_focals(tmp_path):
    poses, focals = make_cambridge(tmp_path, counts=(4, 3), size=(96, 54))
    assert detect_format(tmp_path) == "cambridge"
    frames = read_dataset(tmp_path)
    assert len(frames) == 7
    assert sum(f.split == "test" for f in frames) == 3
    for f in frames:
        np.testing.assert_allclose(f.world_from_cam, poses[f.name], rtol=0, atol=1e-12)
        np.testing.assert_allclose(
            f.K, [[focals[f.name], 0, 47.5], [0, focals[f.name], 26.5], [0, 0, 1]], atol=1e-12
        )
        assert (f.width, f.height) == (96, 54)
        assert f.sequence == f.name.split("/")[0]
        assert f.index == int(f.name.split("frame")[1])
        assert f.image_path.is_absolute() and f.image_path.suffix == ".png"
        assert f.depth_path is None


def test_frames_sorted(tmp_path):
    make_cambridge(tmp_path, counts=(5, 4))
    keys = [(f.sequence, f.index) for f in read_dataset(tmp_path)]
    assert keys == sorted(keys)


def test_target_height_scales_K_and_loading(tmp_path):
    make_cambridge(tmp_path, size=(96, 54))
    native = read_dataset(tmp_path)
    small = read_dataset(tmp_path, options=ReaderOptions(target_height=27))
    for a, b in zip(native, small, strict=True):
        assert (b.width, b.height) == (48, 27)
        assert b.K[0, 0] == pytest.approx(a.K[0, 0] / 2)
        assert (b.K[0, 2], b.K[1, 2]) == pytest.approx(((48 - 1) / 2, (27 - 1) / 2))
        # One world point lands on the same relative image position at both sizes.
        point = transform_points(a.world_from_cam, np.array([[0.1, -0.05, 2.0]]))
        uv_a, _ = project(a.K, a.cam_from_world, point)
        uv_b, _ = project(b.K, b.cam_from_world, point)
        np.testing.assert_allclose((uv_b + 0.5) * 2, uv_a + 0.5, atol=1e-9)
    assert load_frame_rgb(small[0]).shape == (27, 48, 3)
    assert load_rgb(small[0].image_path).shape == (54, 96, 3)


def test_focal_override_needs_no_nvm(tmp_path):
    make_cambridge(tmp_path)
    (tmp_path / "reconstruction.nvm").unlink()
    frames = read_dataset(tmp_path, options=ReaderOptions(focal=80.0))
    assert all(f.K[0, 0] == 80.0 for f in frames)
