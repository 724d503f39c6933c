"""7-Scenes reader: the real stairs sample, intrinsics choices, depth conventions."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from helpers.datasets import make_7scenes, write_image, write_matrix
from helpers.depth_check import depth_agreement
from reloc_cli.data.files import image_size
from reloc_cli.data.images import SEVENSCENES_DEPTH_K, depth_intrinsics, load_depth_m, load_rgb
from reloc_cli.data.options import ReaderOptions
from reloc_cli.data.read import detect_format, read_dataset
from reloc_cli.errors import InputError


@pytest.fixture(scope="module")
def stairs(sample_data):
    return sample_data / "7scenes-stairs"


@pytest.fixture(scope="module")
def stairs_frames(stairs):
    return read_dataset(stairs)


def _by_name(frames):
    return {f.name: f for f in frames}


def test_stairs_frames_and_split(stairs, stairs_frames):
    assert detect_format(stairs) == "7scenes"
    assert len(stairs_frames) == 18
    split_of = {f.sequence: f.split for f in stairs_frames}
    assert split_of == {
        "seq-01": "test",
        "seq-04": "test",
        "seq-02": "train",
        "seq-03": "train",
        "seq-05": "train",
        "seq-06": "train",
    }
    for f in stairs_frames:
        assert f.image_path.is_absolute() and f.image_path.is_file()
        assert f.image_path.name == f"frame-{f.index:06d}.color.jpg"
        assert (f.width, f.height) == (640, 480)
        np.testing.assert_array_equal(f.K, [[525, 0, 320], [0, 525, 240], [0, 0, 1]])
        has_depth = f.sequence in {"seq-01", "seq-02", "seq-03", "seq-04"}
        assert (f.depth_path is not None) == has_depth
        assert not f.depth_registered and f.depth_scale == 1000.0
    assert load_rgb(stairs_frames[0].image_path).shape == (480, 640, 3)


def test_stairs_poses_are_reorthonormalised(stairs, stairs_frames):
    raw = np.loadtxt(stairs / "seq-01" / "frame-000000.pose.txt")
    # The published rotation is measurably not orthonormal ...
    assert abs(np.linalg.det(raw[:3, :3]) - 1.0) > 1e-4
    f = _by_name(stairs_frames)["seq-01/frame-000000"]
    R = f.world_from_cam[:3, :3]
    # ... and the reader hands out a rotation, close to the file's matrix.
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(f.world_from_cam, raw, atol=1e-3)
    np.testing.assert_array_equal(f.world_from_cam[:3, 3], raw[:3, 3])


def test_frames_sorted_by_sequence_and_index(stairs_frames):
    keys = [(f.sequence, f.index) for f in stairs_frames]
    assert keys == sorted(keys)
    assert len(set(keys)) == len(keys)


def test_stairs_depth_loading(stairs_frames):
    f = stairs_frames[0]
    depth = load_depth_m(f)
    assert depth.dtype == np.float32 and depth.shape == (480, 640)
    assert depth.max() < 10.0 and (depth > 0).mean() > 0.5
    np.testing.assert_array_equal(depth_intrinsics(f), SEVENSCENES_DEPTH_K)


def test_stairs_depth_consecutive_frames_agree(stairs_frames):
    """Consecutive frames of seq-01 (about 1 mm apart): depth reprojects within 3 mm.

    The camera hardly moves between them, so this shows the depth camera K and
    the per-frame depth are consistent, not yet the pose direction (next test).
    """
    by = _by_name(stairs_frames)
    agreement = depth_agreement(by["seq-01/frame-000000"], by["seq-01/frame-000001"])
    assert agreement.count > 10_000
    assert agreement.median_m < 0.003


def test_stairs_depth_across_sequences_proves_pose_convention(stairs_frames):
    """seq-02 frame 0 -> seq-04 frame 0: 27 cm and 41 degrees apart.

    Measured median 1.6 cm (7-Scenes depth is a raw Kinect image, its poses come
    from KinectFusion); we accept 2.5 cm. Reading the poses as cam_from_world
    instead gives about 29 cm, so the check separates the conventions.
    """
    by = _by_name(stairs_frames)
    a, b = by["seq-02/frame-000000"], by["seq-04/frame-000000"]
    agreement = depth_agreement(a, b)
    assert agreement.count > 2000
    assert agreement.median_m < 0.025
    a_wrong = dataclasses.replace(a, world_from_cam=a.cam_from_world)
    b_wrong = dataclasses.replace(b, world_from_cam=b.cam_from_world)
    assert depth_agreement(a_wrong, b_wrong).median_m > 0.15


def test_default_intrinsics_scale_with_image_size(tmp_path):
    make_7scenes(tmp_path, size=(320, 240))
    frames = read_dataset(tmp_path, "7scenes")
    # 525 -> 262.5; (320 + 0.5) * 0.5 - 0.5 = 159.75 in the pixel-centre convention.
    np.testing.assert_allclose(frames[0].K, [[262.5, 0, 159.75], [0, 262.5, 119.75], [0, 0, 1]])
    assert (frames[0].width, frames[0].height) == (320, 240)


def test_mixed_sizes_get_their_own_default_K(tmp_path):
    make_7scenes(tmp_path, size=(64, 48))
    write_image(tmp_path / "seq-02" / "frame-000001.color.png", 128, 96, np.random.default_rng(1))
    frames = _by_name(read_dataset(tmp_path))
    assert frames["seq-02/frame-000001"].width == 128
    assert frames["seq-02/frame-000001"].K[0, 0] == pytest.approx(
        2 * frames["seq-01/frame-000000"].K[0, 0]
    )


def test_intrinsics_file_and_overrides(tmp_path):
    poses = make_7scenes(tmp_path)
    K = np.array([[60.0, 0, 31.0], [0, 61.0, 23.5], [0, 0, 1]])
    write_matrix(tmp_path / "intrinsics.txt", K)
    frames = read_dataset(tmp_path)
    for f in frames:
        np.testing.assert_array_equal(f.K, K)
        assert f.depth_registered  # reloc synthetic scenes render depth with the colour camera
        np.testing.assert_allclose(f.world_from_cam, poses[f.name], atol=1e-12)
    over = read_dataset(tmp_path, options=ReaderOptions(focal=70.0, principal_point=(30.0, 20.0)))
    np.testing.assert_array_equal(over[0].K, [[70, 0, 30], [0, 70, 20], [0, 0, 1]])


def test_explicit_K_with_mixed_sizes_is_an_error(tmp_path):
    make_7scenes(tmp_path)
    write_matrix(tmp_path / "intrinsics.txt", np.array([[60.0, 0, 31], [0, 61, 23.5], [0, 0, 1]]))
    write_image(tmp_path / "seq-02" / "frame-000001.color.png", 128, 96, np.random.default_rng(1))
    with pytest.raises(InputError, match="mixed sizes") as exc:
        read_dataset(tmp_path)
    assert "intrinsics.txt" in str(exc.value)


def test_sequence_folders_without_leading_zero_and_jpg(tmp_path):
    make_7scenes(tmp_path, train=("seq-3",), test=("seq-12",), depth=False)
    for png in tmp_path.glob("seq-3/*.color.png"):
        write_image(png.with_suffix(".jpg"), 64, 48, np.random.default_rng(2))
        png.unlink()
    frames = read_dataset(tmp_path)
    assert {f.sequence for f in frames} == {"seq-3", "seq-12"}
    assert all(f.depth_path is None for f in frames)
    assert {f.image_path.suffix for f in frames} == {".jpg", ".png"}


@settings(
    max_examples=10, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    layout=st.dictionaries(
        st.integers(1, 20),
        st.sets(st.integers(0, 999_999), min_size=1, max_size=3),
        min_size=2,
        max_size=4,
    ),
    data=st.data(),
)
def test_frames_sorted_deterministically(tmp_path_factory, layout, data):
    """Any sequences / frame numbers: frames come back sorted by (sequence, index), twice alike."""
    root = tmp_path_factory.mktemp("seven")
    seqs = sorted(layout)
    n_test = data.draw(st.integers(1, len(seqs) - 1))
    rng = np.random.default_rng(0)
    for seq in seqs:
        for index in layout[seq]:
            stem = root / f"seq-{seq:02d}" / f"frame-{index:06d}"
            write_image(stem.with_name(stem.name + ".color.png"), 8, 6, rng)
            write_matrix(stem.with_name(stem.name + ".pose.txt"), np.eye(4))
    (root / "TestSplit.txt").write_text("".join(f"sequence{s}\n" for s in seqs[:n_test]))
    (root / "TrainSplit.txt").write_text("".join(f"sequence{s}\n" for s in seqs[n_test:]))
    frames = read_dataset(root)
    keys = [(f.sequence, f.index) for f in frames]
    assert keys == sorted((f"seq-{s:02d}", i) for s in seqs for i in layout[s])
    assert [f.name for f in read_dataset(root)] == [f.name for f in frames]


def test_header_sizes_match_decoded_images(stairs, tmp_path):
    """image_size reads PNG/JPEG headers (baseline and progressive); other formats are decoded."""
    rng = np.random.default_rng(3)
    image = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    paths = sorted(stairs.glob("seq-0*/frame-*.color.jpg"))[:3]
    for name, params in [
        ("p.jpg", [cv2.IMWRITE_JPEG_PROGRESSIVE, 1]),
        ("b.jpg", []),
        ("a.png", []),
        ("c.bmp", []),
    ]:
        cv2.imwrite(str(tmp_path / name), image, params)
        paths.append(tmp_path / name)
    for path in paths:
        decoded = cv2.imread(str(path))
        assert image_size(path) == (decoded.shape[1], decoded.shape[0]), path
