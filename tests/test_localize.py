"""localize() end to end with a stand-in model that returns exact scene coordinates."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from helpers.stand_in_model import make_images, stand_in_model, truth_frames
from reloc_cli.errors import ConfigError, InputError
from reloc_cli.geometry import pose_errors, scale_intrinsics
from reloc_cli.grid import cell_centres_pixels_np as cell_pixels
from reloc_cli.localization.config import parse_intrinsics
from reloc_cli.localization.inputs import expand_image_paths, loose_images
from reloc_cli.localization.localize import LocalizeConfig, localize, side_file_path
from reloc_cli.localization.pose_file import read_pose_file
from reloc_cli.model.inference import prepare_image
from reloc_cli.scene.data import SceneData
from reloc_cli.scene.io import save_scene
from reloc_cli.solver import SolverOptions

K_NATIVE = np.array([[260.0, 0.0, 150.0], [0.0, 275.0, 131.0], [0.0, 0.0, 1.0]])  # 320x240
# The stand-in runs at 160x120, a quarter of the paper's 640x480: 2.5 px is the paper's
# 10 px in angle. (At 10 px, an outlier that lands within 10 px of its cell now and
# then pulls the least-squares pose by millimetres.)
OPTIONS = SolverOptions(threshold_px=2.5)


@pytest.fixture
def run_dir(tmp_path: Path) -> Path:
    run = tmp_path / "run"
    run.mkdir()
    return run


def _loader(model):
    """A model loader that hands out ``model`` (what localize's model_loader takes)."""
    return lambda path, device: model


def _check_poses(out: Path, images, expect_failed=()):
    records = {r.name: r for r in read_pose_file(out)}
    assert len(records) == len(images)
    for i, img in enumerate(images):
        rec = records[img.path.name]
        if i in expect_failed:
            assert rec.cam_from_world is None and rec.status.startswith("failed:")
            continue
        assert rec.status == "ok"
        t_err, r_err = pose_errors(rec.cam_from_world, img.cam_from_world)
        # the network output is float32 (~1e-7 relative): sub-0.1 mm, not exact
        assert t_err < 1e-4 and r_err < 5e-3
    return records


@pytest.mark.parametrize("solver", ["ours", "opencv", "pycolmap"])
def test_loose_images_with_K_recover_known_poses(tmp_path, run_dir, solver):
    images = make_images(tmp_path / "img", 3, K_NATIVE)
    load = _loader(stand_in_model(images))
    out = tmp_path / "poses.txt"
    config = LocalizeConfig(
        model=run_dir,
        out=out,
        images=(str(tmp_path / "img"),),
        intrinsics=(260.0, 275.0, 150.0, 131.0),
        solver=solver,
        solver_options=OPTIONS,
        device="cpu",
    )
    summary = localize(config, model_loader=load)
    assert summary.num_images == 3 and summary.num_solved == 3
    records = _check_poses(out, images)
    # 20x15 cells, 5 % NaN, 30 % outliers: the inliers are the rest
    assert all(180 <= r.inliers <= 210 for r in records.values())
    side = json.loads(side_file_path(out).read_text())
    assert side["solver"] == solver and side["arch"] == "stand-in" and side["iteration"] == 123
    assert side["solver_options"]["hypotheses"] == 256
    assert side["solver_options"]["threshold_px"] == 2.5
    assert side["scene"] is None and side["intrinsics"] == {"K": [260.0, 275.0, 150.0, 131.0]}
    assert [f["input_size"] for f in side["frames"]] == [[160, 120]] * 3
    assert all(f["network_ms"] >= 0 and f["solver_ms"] > 0 for f in side["frames"])


def test_focal_puts_the_principal_point_at_the_centre(tmp_path, run_dir):
    K = np.array([[250.0, 0.0, 159.5], [0.0, 250.0, 119.5], [0.0, 0.0, 1.0]])
    images = make_images(tmp_path / "img", 2, K, seed=3)
    load = _loader(stand_in_model(images))
    out = tmp_path / "poses.txt"
    config = LocalizeConfig(
        model=run_dir,
        out=out,
        images=(str(tmp_path / "img" / "*.png"),),
        focal=250.0,
        solver_options=OPTIONS,
    )
    localize(config, model_loader=load)
    _check_poses(out, images)


def test_scene_split_and_failed_frame(tmp_path, run_dir):
    images = make_images(tmp_path / "data", 4, K_NATIVE, seed=5)
    frames = truth_frames(images[:1], "train", 0) + truth_frames(images[1:], "test", 1)
    scene = SceneData.bare("fake", tmp_path / "data", frames)
    scene_path = save_scene(tmp_path / "scene.h5", scene)
    model = stand_in_model(images, nan_images=(2,))
    load = _loader(model)
    out = tmp_path / "out" / "poses.txt"
    config = LocalizeConfig(
        model=run_dir, out=out, scene=scene_path, split="test", batch_size=2, solver_options=OPTIONS
    )
    summary = localize(config, model_loader=load)
    assert summary.num_images == 3 and summary.num_failed == 1
    assert model.net.calls == [2, 1]  # batched by --batch-size
    records = _check_poses(out, images[1:], expect_failed=(1,))
    assert records[images[2].path.name].status == "failed:too-few-valid-points"
    side = json.loads(side_file_path(out).read_text())
    assert side["scene"] == str(scene_path.resolve()) and side["split"] == "test"
    assert side["scene_name"] == "fake"
    assert side["counts"] == {"images": 3, "solved": 2, "failed": 1}
    failed = next(f for f in side["frames"] if f["status"] == "failed")
    assert failed["reason"] == "too-few-valid-points" and failed["valid_points"] == 0
    # every=2: the first and third test frames only
    every = localize(
        dataclasses.replace(config, out=tmp_path / "every.txt", every=2),
        model_loader=load,
    )
    assert every.num_images == 2
    _check_poses(tmp_path / "every.txt", images[1::2])  # the failing frame is skipped
    with pytest.raises(ConfigError, match="every must be at least 1"):
        localize(
            dataclasses.replace(config, out=tmp_path / "x.txt", every=0),
            model_loader=load,
        )


def test_image_loader_reads_every_query(tmp_path, run_dir):
    """localize reads each query through the image loader it is given (here a stand-in
    that records the path and serves the file's pixels)."""
    from reloc_cli.data.images import load_rgb

    images = make_images(tmp_path / "img", 3, K_NATIVE, seed=2)
    read: list[Path] = []

    def image_loader(path: Path) -> np.ndarray:
        read.append(Path(path))
        return load_rgb(path)

    out = tmp_path / "poses.txt"
    config = LocalizeConfig(
        model=run_dir, out=out, images=(str(tmp_path / "img"),), batch_size=2,
        intrinsics=(260.0, 275.0, 150.0, 131.0),
        solver_options=OPTIONS,
    )  # fmt: skip
    summary = localize(
        config,
        model_loader=_loader(stand_in_model(images)),
        image_loader=image_loader,
    )
    assert sorted(read) == sorted(img.path for img in images)
    assert summary.num_solved == 3


def test_deterministic_for_a_seed(tmp_path, run_dir):
    images = make_images(tmp_path / "img", 2, K_NATIVE, seed=7)
    load = _loader(stand_in_model(images, outliers=0.6))
    outs = []
    for k in range(2):
        out = tmp_path / f"poses{k}.txt"
        config = LocalizeConfig(
            model=run_dir,
            out=out,
            images=(str(tmp_path / "img"),),
            focal=260.0,
            seed=4,
            solver_options=SolverOptions(hypotheses=64),
        )
        localize(config, model_loader=load)
        outs.append([line.split()[:9] for line in out.read_text().splitlines()])
    assert outs[0] == outs[1]


def test_prepare_image_scales_K_consistently():
    rgb = np.zeros((240, 320, 3), np.uint8)
    img, K_net = prepare_image(rgb, K_NATIVE, 120)
    assert img.shape == (120, 160, 3)
    np.testing.assert_allclose(K_net, scale_intrinsics(K_NATIVE, 0.5, 0.5))
    # A cell's pixel in the network input and its native pixel share one ray.
    xy_net = cell_pixels(15, 20)
    xy_native = (xy_net + 0.5) * 2.0 - 0.5
    ray_net = np.linalg.solve(K_net, np.c_[xy_net, np.ones(len(xy_net))].T)
    ray_native = np.linalg.solve(K_NATIVE, np.c_[xy_native, np.ones(len(xy_net))].T)
    np.testing.assert_allclose(ray_net, ray_native, atol=1e-12)
    assert tuple(cell_pixels(2, 3)[4]) == (11.5, 11.5)  # row 1, column 1


def test_input_errors(tmp_path, run_dir):
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no images"):
        expand_image_paths([str(tmp_path / "empty")])
    with pytest.raises(InputError, match="matches no images"):
        expand_image_paths([str(tmp_path / "*.png")])
    with pytest.raises(InputError, match="not found"):
        expand_image_paths([str(tmp_path / "missing.png")])
    images = make_images(tmp_path / "img", 1, K_NATIVE)
    with pytest.raises(ConfigError, match="--focal F or --K"):
        loose_images([str(images[0].path)], None, None)
    with pytest.raises(ConfigError, match="fx,fy,cx,cy"):
        parse_intrinsics("1,2,3")
    out = tmp_path / "poses.txt"
    out.write_text("old\n")
    with pytest.raises(ConfigError, match="--overwrite"):
        localize(LocalizeConfig(model=run_dir, out=out, images=(str(images[0].path),), focal=1.0))
    with pytest.raises(ConfigError, match="not both"):
        localize(
            LocalizeConfig(
                model=run_dir, out=tmp_path / "p.txt", images=("x",), scene=tmp_path / "s.h5"
            )
        )
    with pytest.raises(ConfigError, match="ours, opencv, pycolmap"):
        localize(LocalizeConfig(model=run_dir, out=tmp_path / "p.txt", solver="magic"))
    assert out.read_text() == "old\n"  # nothing overwritten


def test_names_relative_to_common_folder(tmp_path):
    make_images(tmp_path / "a" / "seq1", 1, K_NATIVE)
    make_images(tmp_path / "a" / "seq2", 1, K_NATIVE, seed=1)
    queries = loose_images([str(tmp_path / "a")], 500.0, None)
    assert [q.name for q in queries] == ["seq1/img-000.png", "seq2/img-000.png"]
    assert queries[0].width == 320 and queries[0].K[0, 2] == pytest.approx(159.5)
