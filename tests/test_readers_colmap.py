"""COLMAP model reader: the real maupertuis model (text), binary models, camera models, splits."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from helpers.datasets import make_colmap_text
from reloc_cli.data.options import ReaderOptions
from reloc_cli.data.read import detect_format, read_dataset
from reloc_cli.errors import InputError
from reloc_cli.geometry import invert_rigid, project, quat_wxyz_to_matrix, rigid


@pytest.fixture(scope="module")
def maupertuis(sample_data):
    return sample_data / "colmap-maupertuis"


def _images_txt(path):
    """name -> (cam_from_world from QW QX QY QZ TX TY TZ, [(x, y, point3D_id)])."""
    lines = [ln for ln in path.read_text().splitlines() if not ln.startswith("#")]
    out = {}
    for header, points in zip(lines[0::2], lines[1::2], strict=True):
        t = header.split()
        values = np.array(points.split(), dtype=np.float64).reshape(-1, 3)
        cam_from_world = rigid(
            quat_wxyz_to_matrix(np.array(t[1:5], float)), np.array(t[5:8], float)
        )
        out[t[9]] = (cam_from_world, values)
    return out


def _points_txt(path):
    rows = [ln.split() for ln in path.read_text().splitlines() if not ln.startswith("#")]
    return {int(r[0]): np.array(r[1:4], float) for r in rows}


def test_maupertuis_frames(maupertuis):
    assert detect_format(maupertuis) == "colmap"
    frames = read_dataset(maupertuis)
    assert [f.name for f in frames] == ["00.jpg", "01.jpg", "02.jpg", "03.jpg"]
    assert [f.split for f in frames] == ["test", "train", "train", "train"]  # every 8th: image 0
    assert [f.index for f in frames] == [0, 1, 2, 3] and {f.sequence for f in frames} == {"seq-0"}
    images = _images_txt(maupertuis / "reconstruction" / "images.txt")
    for f in frames:
        assert (f.width, f.height) == (1919, 1079)
        assert f.image_path == (maupertuis / "images" / f.name).resolve()
        # SIMPLE_PINHOLE 1847.53 959.5 539.5, principal point moved to our pixel centres.
        np.testing.assert_allclose(f.K, [[1847.53, 0, 959.0], [0, 1847.53, 539.0], [0, 0, 1]])
        np.testing.assert_allclose(f.world_from_cam, invert_rigid(images[f.name][0]), atol=1e-5)


def test_maupertuis_points_reproject_onto_their_keypoints(maupertuis):
    """Triangulated points projected with the frames' K and pose land on COLMAP's 2D points."""
    frames = {f.name: f for f in read_dataset(maupertuis)}
    images = _images_txt(maupertuis / "reconstruction" / "images.txt")
    points = _points_txt(maupertuis / "reconstruction" / "points3D.txt")
    for name, (_, obs) in images.items():
        seen = obs[obs[:, 2] >= 0]
        xyz = np.array([points[int(i)] for i in seen[:, 2]])
        uv, z = project(frames[name].K, frames[name].cam_from_world, xyz)
        assert np.all(z > 0)
        errors = np.linalg.norm(uv - (seen[:, :2] - 0.5), axis=1)  # COLMAP pixel centres at +0.5
        assert len(errors) > 100 and np.median(errors) < 1.0


def test_split_file_and_test_every(maupertuis, tmp_path):
    split = tmp_path / "test.txt"
    split.write_text("# test images\n02.jpg\n03.jpg\n")
    frames = read_dataset(maupertuis, options=ReaderOptions(split_file=split))
    assert [f.split for f in frames] == ["train", "train", "test", "test"]
    frames = read_dataset(maupertuis, options=ReaderOptions(test_every=2))
    assert [f.split for f in frames] == ["test", "train", "test", "train"]


def test_model_folder_as_root_and_binary_model(maupertuis, tmp_path):
    direct = read_dataset(maupertuis / "reconstruction", "colmap")
    import pycolmap

    binary = tmp_path / "sparse" / "0"
    binary.mkdir(parents=True)
    pycolmap.Reconstruction(str(maupertuis / "reconstruction")).write_binary(str(binary))
    assert {"cameras.bin", "images.bin", "points3D.bin"} <= {p.name for p in binary.iterdir()}
    from_bin = read_dataset(tmp_path, options=ReaderOptions(image_dir=maupertuis / "images"))
    for a, b in zip(direct, from_bin, strict=True):
        assert a.name == b.name and a.image_path == b.image_path
        np.testing.assert_allclose(a.world_from_cam, b.world_from_cam, atol=1e-12)
        np.testing.assert_array_equal(a.K, b.K)


def test_subfolders_are_sequences(tmp_path):
    names = ("s1/a.png", "s1/b.png", "s2/a.png", "s2/c.png")
    poses = make_colmap_text(tmp_path / "sparse", tmp_path / "images", names=names)
    frames = read_dataset(tmp_path, options=ReaderOptions(test_every=3))
    assert [(f.sequence, f.index) for f in frames] == [("s1", 0), ("s1", 1), ("s2", 0), ("s2", 1)]
    assert [f.split for f in frames] == ["test", "train", "train", "test"]
    for f in frames:
        np.testing.assert_allclose(f.cam_from_world, poses[f.name], atol=1e-12)
        np.testing.assert_allclose(f.K, [[50, 0, 19.5], [0, 51, 14.5], [0, 0, 1]])


@pytest.mark.parametrize(
    ("camera", "ok"),
    [
        ("1 OPENCV 40 30 50 51 20 15 0 0 0 0", True),
        ("1 SIMPLE_RADIAL 40 30 50 20 15 0", True),
        ("1 SIMPLE_RADIAL 40 30 50 20 15 0.01", False),
        ("1 OPENCV 40 30 50 51 20 15 0.1 0 0 0", False),
        ("1 OPENCV_FISHEYE 40 30 50 51 20 15 0 0 0 0", False),
    ],
)
def test_distorted_cameras_are_rejected(tmp_path, camera, ok):
    make_colmap_text(tmp_path / "sparse", tmp_path / "images", camera_line=camera)
    if ok:
        frames = read_dataset(tmp_path, options=ReaderOptions(test_every=2))
        assert frames[0].K[0, 2] == 19.5
    else:
        with pytest.raises(InputError, match="undistort"):
            read_dataset(tmp_path, options=ReaderOptions(test_every=2))


def test_image_size_must_match_camera(maupertuis, tmp_path):
    shutil.copytree(maupertuis / "reconstruction", tmp_path / "reconstruction")
    (tmp_path / "images").mkdir()
    for name in ("00.jpg", "01.jpg", "02.jpg"):
        shutil.copy(maupertuis / "images" / name, tmp_path / "images" / name)
    import cv2

    cv2.imwrite(str(tmp_path / "images" / "03.jpg"), np.zeros((540, 960, 3), np.uint8))
    with pytest.raises(InputError, match="960x540 but camera 1") as exc:
        read_dataset(tmp_path)
    assert "03.jpg" in str(exc.value)
