"""The scene file: round trip, root override, and clear errors for files that are not right."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from reloc_cli.data.frame import Frame
from reloc_cli.errors import SceneFileError
from reloc_cli.geometry import quat_wxyz_to_matrix, rigid
from reloc_cli.scene import io as scene_io
from reloc_cli.scene import schema
from reloc_cli.scene.data import CovisibilityTable, SceneData
from reloc_cli.scene.io import load_scene, save_scene


def _frames(root: Path, rng: np.random.Generator) -> list[Frame]:
    frames = []
    for i in range(5):
        q = rng.normal(size=4)
        K = np.array([[500.0 + i, 0.0, 319.5], [0.0, 510.0, 240.25], [0.0, 0.0, 1.0]])
        frames.append(
            Frame(
                name=f"seq-01/frame-{i:06d}",
                image_path=root / "seq-01" / f"frame-{i:06d}.color.png",
                world_from_cam=rigid(
                    quat_wxyz_to_matrix(q / np.linalg.norm(q)), rng.normal(size=3)
                ),
                K=K,
                width=640,
                height=480,
                split="train" if i < 3 else "test",
                sequence="seq-01" if i < 3 else "seq-02",
                index=i,
                depth_path=(root / "seq-01" / f"frame-{i:06d}.depth.png") if i % 2 == 0 else None,
                depth_scale=1000.0,
                depth_registered=i != 2,
            )
        )
    return frames


def _scene(root: Path, seed: int = 0) -> SceneData:
    rng = np.random.default_rng(seed)
    frames = _frames(root, rng)
    # frame 0: 2 keypoints (2 + 1 observations), frame 1: 1 keypoint, frame 2: none.
    covis = CovisibilityTable(
        kp_offsets_F1=np.array([0, 2, 3, 3, 3, 3], np.int64),
        kp_xy_N2=rng.uniform(0, 400, (3, 2)).astype(np.float32),
        kp_point_xyz_N3=rng.normal(size=(3, 3)).astype(np.float32),
        obs_offsets_N1=np.array([0, 2, 3, 4], np.int64),
        obs_frame_M=np.array([1, 2, 1, 0], np.int64),
        obs_xy_M2=rng.uniform(0, 400, (4, 2)).astype(np.float32),
    )
    return SceneData(
        name="demo",
        root=root,
        frames=frames,
        neighbour_offsets_F1=np.array([0, 2, 4, 6, 6, 6], np.int64),
        neighbour_index=np.array([1, 2, 0, 2, 0, 1], np.int64),
        covis=covis,
        provenance={"covis": "colmap", "neighbours": 2, "counts": {"keypoints": 3}},
    )


def _assert_same(a: SceneData, b: SceneData, root: Path | None = None) -> None:
    assert a.name == b.name
    assert len(a.frames) == len(b.frames)
    for fa, fb in zip(a.frames, b.frames, strict=True):
        assert fa.name == fb.name and fa.split == fb.split and fa.sequence == fb.sequence
        assert fa.index == fb.index and (fa.width, fa.height) == (fb.width, fb.height)
        np.testing.assert_array_equal(fa.K, fb.K)
        np.testing.assert_array_equal(fa.world_from_cam, fb.world_from_cam)
        expected_image = fa.image_path if root is None else root / fa.image_path.relative_to(a.root)
        assert fb.image_path == expected_image
        assert (fa.depth_path is None) == (fb.depth_path is None)
        assert fa.depth_scale == fb.depth_scale and fa.depth_registered == fb.depth_registered
    np.testing.assert_array_equal(a.neighbour_offsets_F1, b.neighbour_offsets_F1)
    np.testing.assert_array_equal(a.neighbour_index, b.neighbour_index)
    for f in range(len(a.frames)):
        ca, cb = a.covis.frame(f), b.covis.frame(f)
        for name in (
            "keypoints_xy_K2",
            "point_xyz_K3",
            "obs_offsets_K1",
            "obs_frame_M",
            "obs_xy_M2",
        ):
            np.testing.assert_array_equal(getattr(ca, name), getattr(cb, name))
    assert b.provenance == a.provenance


def test_round_trip(tmp_path):
    scene = _scene(tmp_path / "data")
    out = save_scene(tmp_path / "scene.h5", scene)
    loaded = load_scene(out)
    _assert_same(scene, loaded)
    assert loaded.root == tmp_path / "data"
    np.testing.assert_array_equal(loaded.neighbours(0), [1, 2])
    np.testing.assert_array_equal(loaded.split_indices("test"), [3, 4])
    with h5py.File(out, "r") as h5:
        # Paths are stored relative to the root; the root once.
        assert h5[schema.FRAMES][schema.FRAME_IMAGE][0].decode() == "seq-01/frame-000000.color.png"
        assert h5.attrs[schema.ATTR_VERSION] == schema.SCHEMA_VERSION


def test_root_override_for_a_moved_dataset(tmp_path):
    scene = _scene(tmp_path / "data")
    save_scene(tmp_path / "scene.h5", scene)
    loaded = load_scene(tmp_path / "scene.h5", root=tmp_path / "moved")
    _assert_same(scene, loaded, root=tmp_path / "moved")
    assert loaded.frames[0].depth_path == tmp_path / "moved" / "seq-01" / "frame-000000.depth.png"


def test_empty_covis_round_trip(tmp_path):
    scene = _scene(tmp_path)
    empty = SceneData(
        scene.name,
        scene.root,
        scene.frames,
        scene.neighbour_offsets_F1,
        scene.neighbour_index,
        CovisibilityTable.empty(len(scene.frames)),
        scene.provenance,
    )
    loaded = load_scene(save_scene(tmp_path / "s.h5", empty))
    assert all(loaded.covis.frame(f).num_keypoints == 0 for f in range(len(loaded.frames)))


def _error(path: Path) -> str:
    with pytest.raises(SceneFileError) as info:
        load_scene(path)
    message = str(info.value)
    assert str(path) in message
    assert "\n" not in message
    return message


def test_missing_file(tmp_path):
    assert "no such scene file" in _error(tmp_path / "nope.h5")


def test_not_hdf5(tmp_path):
    path = tmp_path / "scene.h5"
    path.write_text("just text\n")
    assert "not an HDF5 file" in _error(path)


def test_hdf5_but_not_ours(tmp_path):
    path = tmp_path / "other.h5"
    with h5py.File(path, "w") as h5:
        h5["x"] = np.arange(3)
    assert "not a reloc scene file" in _error(path)


def test_truncated(tmp_path):
    path = save_scene(tmp_path / "scene.h5", _scene(tmp_path))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    assert "truncated or corrupt" in _error(path)


@pytest.mark.parametrize("version", [0, schema.SCHEMA_VERSION + 1])
def test_wrong_schema_version(tmp_path, version):
    path = save_scene(tmp_path / "scene.h5", _scene(tmp_path))
    with h5py.File(path, "a") as h5:
        h5.attrs[schema.ATTR_VERSION] = version
    message = _error(path)
    assert f"schema version {version}" in message
    assert "older" in message if version < schema.SCHEMA_VERSION else "newer" in message


def test_missing_dataset(tmp_path):
    path = save_scene(tmp_path / "scene.h5", _scene(tmp_path))
    with h5py.File(path, "a") as h5:
        del h5[schema.COVIS][schema.COVIS_OBS_XY]
    assert "covis/obs_xy" in _error(path)


def test_inconsistent_offsets(tmp_path):
    path = save_scene(tmp_path / "scene.h5", _scene(tmp_path))
    with h5py.File(path, "a") as h5:
        h5[schema.COVIS][schema.COVIS_KP_OFFSETS][-1] = 99
    assert "inconsistent offsets" in _error(path)


def test_interrupted_save_keeps_the_old_file(tmp_path, monkeypatch):
    path = save_scene(tmp_path / "scene.h5", _scene(tmp_path, seed=1))
    before = path.read_bytes()

    def crash(group, frames, root):
        group["partial"] = np.arange(10)
        raise KeyboardInterrupt

    monkeypatch.setattr(scene_io, "_write_frames", crash)
    with pytest.raises(KeyboardInterrupt):
        save_scene(path, _scene(tmp_path, seed=2))
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.h5"]  # no temporary left


def _with_dense(scene: SceneData) -> SceneData:
    from dataclasses import replace

    from reloc_cli.scene.data import DenseDepth

    depth = np.full((2, 6, 8), np.nan, np.float32)
    depth[0, 2:4, 3:6] = 2.5
    depth[1, 1, 1] = 0.75
    K = np.stack([np.diag([10.0, 10.0, 1.0])] * 2)
    return replace(scene, dense=DenseDepth(np.array([0, 2]), depth, K, 0.5))


def test_dense_depth_round_trip(tmp_path):
    scene = _with_dense(_scene(tmp_path / "data"))
    loaded = load_scene(save_scene(tmp_path / "scene.h5", scene))
    _assert_same(scene, loaded)
    assert loaded.dense is not None and loaded.dense.scale == 0.5
    np.testing.assert_array_equal(loaded.dense.frames_F, [0, 2])
    np.testing.assert_array_equal(loaded.dense.depth_FHW, scene.dense.depth_FHW)  # NaN too
    np.testing.assert_array_equal(loaded.dense.K_F33, scene.dense.K_F33)
    assert loaded.dense.position(2) == 1 and loaded.dense.position(1) is None
    assert load_scene(save_scene(tmp_path / "plain.h5", _scene(tmp_path / "data"))).dense is None


def test_dense_frame_index_out_of_range(tmp_path):
    path = save_scene(tmp_path / "scene.h5", _with_dense(_scene(tmp_path)))
    with h5py.File(path, "a") as h5:
        h5[schema.DENSE][schema.DENSE_FRAMES][1] = 99
    assert "dense frame index out of range" in _error(path)
