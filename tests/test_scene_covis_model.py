"""--covis model: tracks read from a COLMAP model (colmap-maupertuis) and from an NVM
file (a small synthetic Cambridge-style fixture: nvm-aachen has no images)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from reloc_cli.data.options import ReaderOptions
from reloc_cli.errors import InputError
from reloc_cli.geometry import invert_rigid, matrix_to_quat_wxyz, project, rigid
from reloc_cli.scene.covis_model import FrameMatcher, find_model
from reloc_cli.scene.io import load_scene
from reloc_cli.scene.options import PrepareConfig
from reloc_cli.scene.prepare import prepare_scene


def _check_reprojection(scene, tolerance_px: float) -> int:
    """Every keypoint and observation is the projection of its point; returns #keypoints."""
    total = 0
    for f in scene.split_indices("train"):
        c = scene.covis.frame(int(f))
        frame = scene.frames[f]
        if c.num_keypoints == 0:
            continue
        uv, _ = project(frame.K, invert_rigid(frame.world_from_cam), c.point_xyz_K3.astype(float))
        assert np.abs(uv - c.keypoints_xy_K2).max() < tolerance_px
        point_of_obs = np.repeat(np.arange(c.num_keypoints), np.diff(c.obs_offsets_K1))
        assert not np.any(c.obs_frame_M == f)
        for g in np.unique(c.obs_frame_M):
            rows = c.obs_frame_M == g
            other = scene.frames[g]
            assert other.split == "train"
            uv, _ = project(
                other.K,
                invert_rigid(other.world_from_cam),
                c.point_xyz_K3[point_of_obs[rows]].astype(float),
            )
            assert np.abs(uv - c.obs_xy_M2[rows]).max() < tolerance_px
        total += c.num_keypoints
    return total


@pytest.mark.sample_data
def test_colmap_model_tracks(sample_data, tmp_path):
    import pycolmap

    dataset = sample_data / "colmap-maupertuis"
    summary = prepare_scene(
        PrepareConfig(dataset=dataset, out=tmp_path / "s.h5", covis="model", format="colmap"),
    )
    scene = load_scene(summary.out)
    assert scene.provenance["model_kind"] == "colmap"

    # Expected, straight from pycolmap: per training image, the points whose point is
    # also seen by another training image (points at one float32 position are one point).
    rec = pycolmap.Reconstruction(find_model(dataset))
    train_names = {Path(fr.image_path).name for fr in scene.frames if fr.split == "train"}
    image_of = {i: im.name for i, im in rec.images.items()}
    seen_by: dict[tuple, set[str]] = {}
    for point in rec.points3D.values():
        key = tuple(np.asarray(point.xyz, np.float32).tolist())
        seen_by.setdefault(key, set()).update(image_of[e.image_id] for e in point.track.elements)
    expected = sum(len(s & train_names) for s in seen_by.values() if len(s & train_names) >= 2)
    assert expected > 100
    assert summary.keypoints == expected
    # The model's own poses are the frames' poses: observations agree to COLMAP's error.
    assert _check_reprojection(scene, tolerance_px=4.0) == expected
    assert summary.counts["observations_dropped_reprojection"] == 0


def _write_cambridge_with_points(root: Path, size=(160, 90), focal=120.0, seed=0):
    """Cambridge layout: split files, PNG images and an NVM (.jpg names) with 3D points."""
    rng = np.random.default_rng(seed)
    width, height = size
    centre_px = np.array([(width - 1) / 2, (height - 1) / 2])
    K = np.array([[focal, 0, centre_px[0]], [0, focal, centre_px[1]], [0, 0, 1]])
    names = [f"seq1/frame{i:05d}" for i in range(4)] + ["seq2/frame00100"]
    world_from_cams = [rigid(np.eye(3), [0.3 * i, 0.05 * i, 0.0]) for i in range(5)]
    points = rng.uniform([-1.0, -0.5, 4.0], [2.0, 0.5, 6.0], (40, 3))
    header = ["Visual Landmark Dataset V1", "ImageFile, Camera Position [X Y Z W P Q R]", ""]
    splits = {"train": header.copy(), "test": header.copy()}
    cams = []
    for i, (name, wfc) in enumerate(zip(names, world_from_cams, strict=True)):
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(
            str(root / f"{name}.png"), rng.integers(0, 255, (height, width, 3), dtype=np.uint8)
        )
        q = matrix_to_quat_wxyz(invert_rigid(wfc)[:3, :3])
        pose = " ".join(repr(float(v)) for v in (*wfc[:3, 3], *q))
        splits["test" if i == 4 else "train"].append(f"{name}.png {pose}")
        cams.append(
            f"{name}.jpg {focal!r} {' '.join(repr(float(v)) for v in (*q, *wfc[:3, 3]))} 0 0"
        )
    for split, lines in splits.items():
        (root / f"dataset_{split}.txt").write_text("\n".join(lines) + "\n")
    point_lines = []
    for p, xyz in enumerate(points):
        obs = []
        for c in rng.choice(5, size=int(rng.integers(1, 5)), replace=False):
            uv, _ = project(K, invert_rigid(world_from_cams[c]), xyz[None])
            x, y = (float(v) for v in uv[0] - centre_px)
            obs.append(f"{c} {p} {x!r} {y!r}")
        point_lines.append(
            f"{' '.join(map(repr, xyz.tolist()))} 128 128 128 {len(obs)} {' '.join(obs)}"
        )
    nvm = ["NVM_V3", "", str(len(cams)), *cams, "", str(len(points)), *point_lines, "", "0", ""]
    (root / "reconstruction.nvm").write_text("\n".join(nvm))
    return points


@pytest.mark.parametrize("target_height", [None, 45])
def test_nvm_model_tracks(tmp_path, target_height):
    dataset = tmp_path / "cambridge"
    points = _write_cambridge_with_points(dataset)
    summary = prepare_scene(
        PrepareConfig(
            dataset=dataset,
            out=tmp_path / "s.h5",
            covis="model",
            reader=ReaderOptions(target_height=target_height),
        ),
    )
    scene = load_scene(summary.out)
    assert scene.provenance["model_kind"] == "nvm"
    assert summary.counts["model_points3D"] == len(points)
    assert summary.keypoints > 20
    # Positions relative to the image centre, scaled with the images, are exact projections.
    assert _check_reprojection(scene, tolerance_px=1e-3) == summary.keypoints
    assert summary.counts["observations_dropped_reprojection"] == 0


def test_frame_matcher_uses_longest_trailing_path_without_extension(tmp_path):
    from reloc_cli.data.frame import Frame

    def frame(rel: str) -> Frame:
        return Frame(rel, tmp_path / rel, np.eye(4), np.eye(3), 4, 4, "train", "s", 0)

    frames = [frame("seq1/frame00001.png"), frame("seq2/frame00001.png"), frame("images/03.png")]
    match = FrameMatcher(frames, tmp_path)
    assert match("seq1/frame00001.jpg") == 0
    assert match("seq2/frame00001.jpg") == 1
    assert match("03.jpg") == 2
    assert match("frame00001.jpg") == -1  # ambiguous: never guessed
    assert match("seq3/frame00009.jpg") == -1


def test_no_model_is_a_clear_error(tmp_path):
    with pytest.raises(InputError, match="no model found"):
        find_model(tmp_path)
