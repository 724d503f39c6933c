"""`reloc map` on rendered photos: the test frames do not shape the training map, and
a photo set of two unrelated places is refused (pycolmap runs: slow).

Leak-free by construction: the test split is chosen before mapping, the map is made
from the training photos alone, and the test photos are registered into it after
(poses only). So mapping the same photos without the test ones (``--test-fraction
0``) gives the same training map: the same training poses, points and tracks, which
is all `prepare --covis model` reads (the training targets).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pycolmap
import pytest

from reloc_cli.data.map_dataset import MODEL_DIR
from reloc_cli.mapping.pipeline import MapConfig, MapError, map_scene
from reloc_cli.mapping.sfm import SfmOptions
from reloc_cli.synth.config import SynthConfig, intrinsics
from reloc_cli.synth.render import build_scene, render_frame
from reloc_cli.synth.writer import plan_sequences

pytestmark = pytest.mark.slow

FRAMES = 40
WIDTH, HEIGHT = 320, 240


def _photos(folder: Path, seed: int = 0, frames: int = FRAMES, prefix: str = "") -> list[str]:
    """A loop of rendered photos through the synthetic room of ``seed``."""
    config = SynthConfig(
        width=WIDTH, height=HEIGHT, frames_per_sequence=frames, train_sequences=1,
        test_sequences=1, seed=seed,
    )  # fmt: skip
    scene, K = build_scene(config), intrinsics(config)
    folder.mkdir(parents=True, exist_ok=True)
    names = []
    for i, world_from_cam in enumerate(plan_sequences(config)[0].world_from_cam_F44):
        rgb, _ = render_frame(scene, world_from_cam, K, WIDTH, HEIGHT)
        names.append(f"{prefix}{i:04d}.png")
        cv2.imwrite(str(folder / names[-1]), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    return names


def _config(folder: Path, out: Path, **kw) -> MapConfig:
    return MapConfig(input=folder, out=out, sfm=SfmOptions(num_threads=1), **kw)


def _training_targets(out: Path, names: set[str]):
    """name -> (cam_from_world, [(point xyz, sorted observing names)] of its points)."""
    model = pycolmap.Reconstruction(out / MODEL_DIR)
    by_id = {i: im.name for i, im in model.images.items()}
    targets = {}
    for image in model.images.values():
        if image.name not in names:
            continue
        points = []
        for p in image.points2D:
            if p.has_point3D():
                point = model.points3D[p.point3D_id]
                seen = sorted(by_id[e.image_id] for e in point.track.elements)
                points.append((tuple(np.round(point.xyz, 9)), tuple(seen)))
        pose = np.round(np.asarray(image.cam_from_world().matrix()), 9)
        targets[image.name] = (pose.tobytes(), sorted(points))
    return targets


def test_dropping_the_test_photos_leaves_the_training_targets_identical(tmp_path):
    names = _photos(tmp_path / "all")
    full = map_scene(_config(tmp_path / "all", tmp_path / "full"))
    tests = [n for n in (tmp_path / "full" / "test_images.txt").read_text().split() if n[0] != "#"]
    tests = [n for n in tests if n.endswith(".png")]
    assert 3 <= len(tests) < FRAMES // 4 and full.meta["counts"]["test"] == len(tests)
    # the test photos are in the model (registered after), with poses and no points
    model = pycolmap.Reconstruction(tmp_path / "full" / MODEL_DIR)
    test_images = [im for im in model.images.values() if im.name in tests]
    assert len(test_images) == len(tests)
    assert all(im.num_points3D == 0 for im in test_images)
    for point in model.points3D.values():
        assert not {model.images[e.image_id].name for e in point.track.elements} & set(tests)

    # The same photos without the test ones, and no test split of their own.
    (tmp_path / "train").mkdir()
    for name in names:
        if name not in tests:
            os.link(tmp_path / "all" / name, tmp_path / "train" / name)
    alone = map_scene(_config(tmp_path / "train", tmp_path / "alone", test_fraction=0.0))
    train = set(names) - set(tests)
    assert alone.meta["counts"]["test"] == 0 and alone.registered == full.registered - len(tests)
    a, b = _training_targets(tmp_path / "full", train), _training_targets(tmp_path / "alone", train)
    assert set(a) == set(b) and len(a) >= 0.9 * len(train)
    assert a == b  # poses, points and tracks, bit for bit (to 1e-9)
    assert (
        json.loads((tmp_path / "full" / "map.json").read_text())["model"]["checks"]["problems"]
        == []
    )


def test_two_unrelated_halves_are_caught(tmp_path):
    """Photos of two different rooms in one folder: the view graph has two groups that
    share no view; the map says so, and names the fix, instead of writing half a map."""
    _photos(tmp_path / "mixed", seed=0, frames=24, prefix="a")
    _photos(tmp_path / "mixed", seed=7, frames=24, prefix="b")
    with pytest.raises(MapError) as info:
        map_scene(_config(tmp_path / "mixed", tmp_path / "out"))
    message = str(info.value)
    assert "groups that share no matched view" in message and "--no-check" in message
    assert "\n" not in message
    # --no-check: written, with the warning in the summary and in map.json
    summary = map_scene(_config(tmp_path / "mixed", tmp_path / "out", check=False))
    assert any("WARNING" in m and "groups" in m for m in summary.messages)
    assert summary.meta["model"]["checks"]["problems"]
