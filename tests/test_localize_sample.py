"""localize on real images (hololens-cafe: 540x360, fx != fy, off-centre principal point).

The stand-in network returns, for each output cell, the world point that the real
registered depth map and the published pose give at that cell's native pixel
(nearest depth sample; no depth -> NaN). These coordinates agree with the published
pose by construction, so localizing the scene's test split with the default solver
options must give the poses back to float32 precision: what is tested is the chain
on real files (decoding, resizing with sx != sy, the off-centre K, cell centres).
"""

from __future__ import annotations

import numpy as np
import pytest

from helpers.stand_in_model import LookupNet, image_key, network_input
from reloc_cli.data.images import load_depth_m, load_rgb
from reloc_cli.data.read import read_dataset
from reloc_cli.geometry import pose_errors, transform_points, unproject
from reloc_cli.localization.localize import LocalizeConfig, localize
from reloc_cli.localization.pose_file import read_pose_file
from reloc_cli.model.inference import InferenceModel
from reloc_cli.scene.data import SceneData
from reloc_cli.scene.io import save_scene

pytestmark = pytest.mark.sample_data
MODEL_HEIGHT = 360  # native height: the width becomes 544, so sx != sy


def _depth_coordinates(frame, net_w: int, net_h: int) -> np.ndarray:
    depth = load_depth_m(frame)
    r, c = np.meshgrid(np.arange(net_h // 8), np.arange(net_w // 8), indexing="ij")
    u = (8 * c + 3.5 + 0.5) * frame.width / net_w - 0.5
    v = (8 * r + 3.5 + 0.5) * frame.height / net_h - 0.5
    uv = np.stack([u.ravel(), v.ravel()], axis=1)
    z = depth[np.clip(np.rint(uv[:, 1]).astype(int), 0, frame.height - 1),
              np.clip(np.rint(uv[:, 0]).astype(int), 0, frame.width - 1)]  # fmt: skip
    xyz = transform_points(frame.world_from_cam, unproject(frame.K, uv, z))
    xyz[z <= 0] = np.nan
    return xyz.T.reshape(3, net_h // 8, net_w // 8)


def test_hololens_test_split(sample_data, tmp_path):
    frames = read_dataset(sample_data / "hololens-cafe")
    test = [f for f in frames if f.split == "test"][:6]
    scene = SceneData.bare("hololens-cafe", sample_data / "hololens-cafe", test)
    scene_path = save_scene(tmp_path / "scene.h5", scene)
    table = {}
    for f in test:
        net_in = network_input(load_rgb(f.image_path), MODEL_HEIGHT)
        assert net_in.shape[:2] == (360, 544)
        table[image_key(net_in)] = _depth_coordinates(f, net_in.shape[1], net_in.shape[0])
    model = InferenceModel(
        LookupNet(table),
        MODEL_HEIGHT,
        arch="stand-in",
        image_width=544,
        scene_name="cafe",
        loss_spec="ang",
        iteration=1,
    )
    (tmp_path / "run").mkdir()
    out = tmp_path / "poses.txt"
    summary = localize(
        LocalizeConfig(model=tmp_path / "run", out=out, scene=scene_path),
        model_loader=lambda path, device: model,
    )
    assert summary.num_solved == len(test)
    gt = {f.name: f.cam_from_world for f in test}
    valid = {r.record.name: r.valid_points for r in summary.frames}
    for rec in read_pose_file(out):
        t_err, r_err = pose_errors(rec.cam_from_world, gt[rec.name])
        assert t_err < 1e-4 and r_err < 1e-3, (rec.name, t_err, r_err)  # measured ~1e-8
        assert rec.inliers == valid[rec.name]  # every cell with depth fits the true pose
