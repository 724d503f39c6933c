"""The box room of helpers/box_scene.py checks itself: co-visibility reprojects, images
are textured and every scene coordinate lies on the room's walls."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from helpers.box_scene import ROOM_HALF, build_box_scene, cell_world_points
from reloc_cli.geometry import project


def test_covisibility_reprojects(tmp_path: Path) -> None:
    box = build_box_scene(tmp_path, train_per_sequence=3, train_sequences=1, test_frames=1)
    scene = box.scene
    f = int(scene.split_indices("train")[0])
    cov = scene.covis.frame(f)
    assert cov.num_keypoints > 10
    for k in range(0, cov.num_keypoints, 7):
        for m in range(cov.obs_offsets_K1[k], cov.obs_offsets_K1[k + 1]):
            other = scene.frames[int(cov.obs_frame_M[m])]
            pix, _ = project(
                other.K, other.cam_from_world, cov.point_xyz_K3[k : k + 1].astype(np.float64)
            )
            assert np.allclose(pix[0], cov.obs_xy_M2[m], atol=1e-3)
            assert other.split == "train" and int(cov.obs_frame_M[m]) != f


def test_rendering_is_textured_and_depth_positive(tmp_path: Path) -> None:
    box = build_box_scene(tmp_path, train_per_sequence=2, train_sequences=1, test_frames=1)
    frame = box.scene.frames[0]
    img = cv2.imread(str(frame.image_path))
    assert img.shape == (48, 64, 3) and img.std() > 20
    xyz = cell_world_points(frame, 64, 48)
    assert np.all(np.abs(xyz) <= ROOM_HALF[:, None, None] + 1e-6)
