"""prepare with COLMAP on real images (hololens-cafe): the triangulated points lie
on the surfaces the HoloLens depth maps describe."""

from __future__ import annotations

import numpy as np
import pytest

from reloc_cli.data.images import depth_intrinsics, load_depth_m
from reloc_cli.geometry import transform_points, unproject
from reloc_cli.scene.io import load_scene
from reloc_cli.scene.options import PrepareConfig
from reloc_cli.scene.prepare import prepare_scene

pytestmark = pytest.mark.sample_data

TRAIN_FRAMES = 20


def point_to_depth_distances(scene) -> np.ndarray:
    """For every stored keypoint: distance (m) between its triangulated point and the
    point the frame's depth map gives at that pixel (pixels without depth skipped)."""
    out = []
    for f in scene.split_indices("train"):
        frame = scene.frames[f]
        covis = scene.covis.frame(int(f))
        if covis.num_keypoints == 0:
            continue
        depth = load_depth_m(frame)
        uv = np.rint(covis.keypoints_xy_K2).astype(int)
        inside = (
            (uv[:, 0] >= 0)
            & (uv[:, 0] < depth.shape[1])
            & (uv[:, 1] >= 0)
            & (uv[:, 1] < depth.shape[0])
        )
        uv, xyz = uv[inside], covis.point_xyz_K3[inside]
        z = depth[uv[:, 1], uv[:, 0]]
        valid = z > 0
        cam = unproject(depth_intrinsics(frame), uv[valid].astype(float), z[valid])
        world = transform_points(frame.world_from_cam, cam)
        out.append(np.linalg.norm(world - xyz[valid], axis=1))
    return np.concatenate(out)


def test_hololens_points_lie_on_the_depth_maps(sample_data, tmp_path):
    dataset = sample_data / "hololens-cafe"
    config = PrepareConfig(
        dataset=dataset,
        out=tmp_path / "scene.h5",
        workdir=tmp_path / "work",
        max_train_frames=TRAIN_FRAMES,
    )
    summary = prepare_scene(config)
    scene = load_scene(summary.out)
    assert summary.frames_train == TRAIN_FRAMES
    assert summary.keypoints_per_train_frame > 100
    distances = point_to_depth_distances(scene)
    assert len(distances) > 0.5 * summary.keypoints  # most keypoints have depth
    median = float(np.median(distances))
    assert median < 0.03, f"median point-to-depth distance {median * 100:.1f} cm"
    # Image paths resolve to the real files through the stored root.
    assert all(fr.image_path.is_file() for fr in scene.frames)
    assert scene.provenance["pycolmap_version"] and scene.provenance["covis"] == "colmap"
