"""DSAC*/ACE layout reader: the real hololens-cafe sample and synthetic variants."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from helpers.datasets import make_dsac
from helpers.depth_check import depth_agreement
from reloc_cli.data.images import depth_intrinsics, load_depth_m
from reloc_cli.data.options import ReaderOptions
from reloc_cli.data.read import detect_format, read_dataset


@pytest.fixture(scope="module")
def cafe(sample_data):
    return sample_data / "hololens-cafe"


@pytest.fixture(scope="module")
def cafe_frames(cafe):
    return read_dataset(cafe)


def test_cafe_counts_split_and_K(cafe, cafe_frames):
    assert detect_format(cafe) == "dsac"
    train = [f for f in cafe_frames if f.split == "train"]
    test = [f for f in cafe_frames if f.split == "test"]
    assert (len(train), len(test)) == (175, 25)
    assert all(f.index % 8 == 0 for f in test) and not any(f.index % 8 == 0 for f in train)
    assert {f.index for f in cafe_frames} == set(range(3, 203))
    for f in cafe_frames:
        assert f.sequence == f.split and f.name == f"{f.split}/{f.index:05d}"
        assert (f.width, f.height) == (540, 360)
        assert f.depth_registered and f.depth_path is not None and f.depth_path.is_file()
        raw = np.loadtxt(f.image_path.parents[1] / "calibration" / f"{f.index:05d}.txt")
        np.testing.assert_array_equal(f.K, raw)
    K = cafe_frames[0].K
    assert K[0, 0] == pytest.approx(495.57, abs=0.01) and K[1, 1] == pytest.approx(495.48, abs=0.01)
    assert K[0, 2] == pytest.approx(269.50, abs=0.01) and K[1, 2] == pytest.approx(169.19, abs=0.01)
    assert K[1, 2] != pytest.approx((360 - 1) / 2, abs=1.0)  # really off-centre


def test_cafe_sorted(cafe_frames):
    keys = [(f.sequence, f.index) for f in cafe_frames]
    assert keys == sorted(keys)


def test_cafe_depth_reprojects_between_nearby_frames(cafe_frames):
    """train/00003 -> train/00010 (12 cm, 7 degrees apart): median |dz| under 2 cm.

    Measured 3.3 mm; with the poses read as cam_from_world it is 86 cm.
    """
    by = {f.name: f for f in cafe_frames}
    a, b = by["train/00003"], by["train/00010"]
    assert np.linalg.norm(a.world_from_cam[:3, 3] - b.world_from_cam[:3, 3]) > 0.1
    depth = load_depth_m(a)
    assert depth.shape == (360, 540) and depth.dtype == np.float32
    np.testing.assert_array_equal(depth_intrinsics(a), a.K)
    agreement = depth_agreement(a, b)
    assert agreement.count > 5000
    assert agreement.median_m < 0.02
    wrong = depth_agreement(
        dataclasses.replace(a, world_from_cam=a.cam_from_world),
        dataclasses.replace(b, world_from_cam=b.cam_from_world),
    )
    assert not wrong.median_m < 0.3


def test_single_focal_calibration_centres_principal_point(tmp_path):
    poses = make_dsac(tmp_path, calibration="focal", size=(40, 30), depth=False)
    frames = read_dataset(tmp_path)
    for f in frames:
        np.testing.assert_array_equal(f.K, [[50.5, 0, 19.5], [0, 50.5, 14.5], [0, 0, 1]])
        np.testing.assert_allclose(f.world_from_cam, poses[f.name], atol=1e-12)
        assert f.depth_path is None


def test_ace_style_names_give_sequences(tmp_path):
    make_dsac(tmp_path, counts=(3, 2), prefix="seq-01-frame-0")
    frames = read_dataset(tmp_path, "dsac")
    assert {f.sequence for f in frames} == {"seq-01"}
    assert [f.index for f in frames if f.split == "train"] == [0, 1, 2]


def test_focal_override(tmp_path):
    make_dsac(tmp_path)
    frames = read_dataset(tmp_path, options=ReaderOptions(focal=33.0))
    assert all(f.K[0, 0] == f.K[1, 1] == 33.0 for f in frames)
    assert frames[0].K[0, 2] == 18.25  # principal point of the calibration file kept
