"""A run knows its scene: `train` records the scene file in config.json, and `localize
IMAGES --model RUN` with no other flag takes the camera and the refinement references
from it; another --scene is refused naming both, a moved or changed scene file is one
line naming the flag, and every flag stays an override."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from helpers.stand_in_model import make_images, stand_in_model, truth_frames
from helpers.tiny_run import tiny
from reloc_cli.data.map_dataset import MAP_FILE, MAP_FORMAT
from reloc_cli.errors import ConfigError, InputError
from reloc_cli.geometry import pose_errors
from reloc_cli.localization.localize import LocalizeConfig, localize, references_path
from reloc_cli.localization.pose_file import read_pose_file
from reloc_cli.localization.run_scene import read_run_scene
from reloc_cli.mapping.camera import MapCamera, PinholeCamera
from reloc_cli.scene.data import SceneData
from reloc_cli.scene.io import load_scene, save_scene
from reloc_cli.solver import SolverOptions
from reloc_cli.training.config import TrainConfig
from reloc_cli.training.run_folder import RunFolder, RunMetadata
from reloc_cli.training.scene_record import frames_digest, record_scene

K = np.array([[260.0, 0.0, 150.0], [0.0, 275.0, 131.0], [0.0, 0.0, 1.0]])  # 320x240
OPTIONS = SolverOptions(threshold_px=2.5)


def _scene(tmp_path: Path, name: str = "scene.h5", seed: int = 0, root: Path | None = None):
    """A scene of four 320x240 training frames with K; returns (path, images of it)."""
    images = make_images(tmp_path / f"frames-{seed}", 4, K, seed=seed)
    frames = truth_frames(images, "train", 0)
    scene = SceneData.bare(f"scene-{seed}", root or tmp_path, frames)
    return save_scene(tmp_path / name, scene), images


def _run(tmp_path: Path, scene_path: Path) -> Path:
    """A run folder whose config.json records ``scene_path`` as train writes it."""
    run = RunFolder(tmp_path / "run")
    run.path.mkdir(exist_ok=True)
    config = TrainConfig(scene_path=scene_path, out_dir=run.path, arch="tiny")
    meta = RunMetadata("tiny", 120, 160, (0.0, 0.0, 0.0), "scene-0", "ang", 4)
    record = record_scene(scene_path, load_scene(scene_path))
    run.write_config(config, meta, scene=record.to_dict())
    return run.path


def _localize(tmp_path: Path, run: Path, queries, **kw):
    out = tmp_path / "poses.txt"
    config = LocalizeConfig(
        model=run, out=out, solver_options=OPTIONS, device="cpu", overwrite=True, **kw
    )
    return localize(config, model_loader=lambda p, d: stand_in_model(queries)), out


def test_train_records_the_scene_in_the_run_folder(box, tmp_path):
    from reloc_cli.training.loop import train

    train(tiny(box, tmp_path / "run", iterations=2, checkpoint_every=2, log_every=1))
    stored = RunFolder(tmp_path / "run").stored()
    record = stored.scene
    assert Path(record["path"]) == box.path.resolve()
    assert record["size"] == box.path.stat().st_size
    assert record["name"] == box.scene.name
    assert record["frames_digest"] == frames_digest(load_scene(box.path))
    assert len(record["sha256"]) == 64 and record["cameras"] == []
    first = box.scene.frames[int(box.scene.split_indices("train")[0])]
    assert record["intrinsics"][0]["width"] == first.width
    np.testing.assert_allclose(record["intrinsics"][0]["K"], first.K)
    assert read_run_scene(tmp_path / "run" / "checkpoint.pt").record.name == box.scene.name


def test_loose_images_take_the_run_scenes_intrinsics(tmp_path):
    scene_path, _ = _scene(tmp_path)
    run = _run(tmp_path, scene_path)
    queries = make_images(tmp_path / "new", 2, K, seed=5)
    summary, out = _localize(tmp_path, run, queries, images=(str(tmp_path / "new"),))
    assert summary.num_solved == 2
    for rec, img in zip(read_pose_file(out), queries, strict=True):
        t_err, r_err = pose_errors(rec.cam_from_world, img.cam_from_world)
        assert t_err < 1e-4 and r_err < 5e-3  # the scene's K, not a guess
    side = json.loads(Path(f"{out}.json").read_text())
    assert side["intrinsics"]["run_scene"] == str(scene_path.resolve())
    assert side["run_scene"] == str(scene_path.resolve())
    # an override: a wrong --focal is taken as given (and the poses are then off)
    _localize(tmp_path, run, queries, images=(str(tmp_path / "new"),), focal=200.0)
    side = json.loads(Path(f"{out}.json").read_text())
    assert side["intrinsics"] == {"focal": 200.0}


def test_an_image_of_another_size_names_the_runs_scene(tmp_path):
    scene_path, _ = _scene(tmp_path)
    run = _run(tmp_path, scene_path)
    queries = make_images(tmp_path / "new", 1, K, size=(200, 100), seed=5)
    with pytest.raises(InputError) as info:
        _localize(tmp_path, run, queries, images=(str(tmp_path / "new"),))
    message = str(info.value)
    assert "200x100" in message and "320x240" in message and "--K" in message
    assert "\n" not in message


def test_a_map_datasets_camera_is_recorded_and_undistorts_queries(tmp_path):
    camera = MapCamera(
        1, "SIMPLE_RADIAL", 320, 240, (262.0, 160.0, 120.0, 0.01),
        PinholeCamera(318, 238, (262.0, 262.0, 159.0, 119.0)), 4,
    )  # fmt: skip
    dataset = tmp_path / "my-map"
    dataset.mkdir()
    meta = {"format": MAP_FORMAT, "version": 1, "cameras": [camera.to_dict()]}
    (dataset / MAP_FILE).write_text(json.dumps(meta))
    scene_path, _ = _scene(tmp_path, root=dataset)
    run = _run(tmp_path, scene_path)
    shutil.rmtree(dataset)  # the run keeps the camera: the dataset may move
    from reloc_cli.localization.inputs import loose_images

    queries = make_images(tmp_path / "new", 2, K, seed=5)
    loaded = loose_images((str(tmp_path / "new"),), None, None, None, read_run_scene(run))
    assert [q.camera for q in loaded] == [camera, camera]
    assert (loaded[0].width, loaded[0].height) == (318, 238)
    np.testing.assert_allclose(loaded[0].K, camera.undistorted.K)
    assert len(queries) == 2


def test_the_run_scene_refines_loose_images_and_flags_override(tmp_path):
    scene_path, _ = _scene(tmp_path)
    run = read_run_scene(_run(tmp_path, scene_path))
    out = tmp_path / "p.txt"
    loose = LocalizeConfig(model=tmp_path / "run", out=out, images=("x.png",))
    assert references_path(loose, run) == scene_path.resolve()
    other, _ = _scene(tmp_path, "other.h5", seed=1)
    given = LocalizeConfig(model=tmp_path / "run", out=out, images=("x.png",), references=other)
    assert references_path(given, run) == other
    off = LocalizeConfig(model=tmp_path / "run", out=out, images=("x.png",), photometric=False)
    assert references_path(off, run) is None


@pytest.mark.parametrize("how", ["moved", "changed"])
def test_a_moved_or_changed_scene_file_is_one_line_naming_the_flag(tmp_path, how):
    scene_path, _ = _scene(tmp_path)
    run = _run(tmp_path, scene_path)
    if how == "moved":
        scene_path.rename(tmp_path / "elsewhere.h5")
    else:
        other, _ = _scene(tmp_path, "other.h5", seed=1)
        shutil.copyfile(other, scene_path)
    queries = make_images(tmp_path / "new", 1, K, seed=5)
    with pytest.raises(InputError) as info:
        _localize(tmp_path, run, queries, images=(str(tmp_path / "new"),))
    message = str(info.value)
    assert str(scene_path.resolve()) in message and "--references" in message
    assert ("(moved or deleted)" in message) == (how == "moved") and "\n" not in message
    # the refinement off, or other references: no scene file needed
    summary, _ = _localize(
        tmp_path, run, queries, images=(str(tmp_path / "new"),), photometric=False
    )
    assert summary.num_solved == 1


def test_a_copied_or_touched_scene_file_is_the_same_scene(tmp_path):
    scene_path, images = _scene(tmp_path)
    run = _run(tmp_path, scene_path)
    os.utime(scene_path, ns=(1, 1))  # the time changed, not the bytes
    assert read_run_scene(run).record.state_of() == "same"
    copy = tmp_path / "copy.h5"
    shutil.copyfile(scene_path, copy)
    test_frames = make_images(tmp_path / "t", 1, K, seed=7)
    summary, _ = _localize(tmp_path, run, images, scene=copy, split="train")
    assert summary.num_solved == 4
    assert len(test_frames) == 1


def test_another_scene_is_refused_naming_both(tmp_path):
    scene_path, _ = _scene(tmp_path)
    run = _run(tmp_path, scene_path)
    other, other_images = _scene(tmp_path, "other.h5", seed=1)
    with pytest.raises(ConfigError) as info:
        _localize(tmp_path, run, other_images, scene=other, split="train")
    message = str(info.value)
    assert str(other) in message and str(scene_path.resolve()) in message
    assert "'scene-1'" in message and "'scene-0'" in message and "--other-scene" in message
    summary, _ = _localize(
        tmp_path, run, other_images, scene=other, split="train", other_scene=True
    )
    assert summary.num_solved == 4


def test_a_run_without_a_record_behaves_as_before(tmp_path):
    queries = make_images(tmp_path / "new", 1, K, seed=5)
    (tmp_path / "run").mkdir()
    with pytest.raises(ConfigError, match="loose images need intrinsics"):
        _localize(tmp_path, tmp_path / "run", queries, images=(str(tmp_path / "new"),))
    summary, _ = _localize(
        tmp_path, tmp_path / "run", queries, images=(str(tmp_path / "new"),),
        intrinsics=(260.0, 275.0, 150.0, 131.0),
    )  # fmt: skip
    assert summary.num_solved == 1
