"""--known-distance on a real scene: the metric scale it gives agrees with the
similarity onto the true poses within 2% (hololens-cafe; a pycolmap run: slow).

The first 64 of hololens-cafe's photos (about 10 m of walk) are mapped as a folder
with ``--known-distance`` between the two photos whose HoloLens camera centres are
farthest apart, at their HoloLens distance. The map is then in metres, so the
least-squares similarity of its camera centres onto the HoloLens centres has a scale
of 1 up to the map's error between those two photos.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from reloc_cli.data.read import read_dataset
from reloc_cli.mapping.frame import compare_poses
from reloc_cli.mapping.pipeline import MapConfig, map_scene
from reloc_cli.mapping.sfm import SfmOptions

pytestmark = pytest.mark.slow

PHOTOS = 64


def test_known_distance_gives_the_scale_of_the_true_poses(sample_data, tmp_path):
    frames = read_dataset(sample_data / "hololens-cafe", "dsac")  # train and test frames
    frames = sorted(frames, key=lambda f: Path(f.image_path).name)[:PHOTOS]  # in time order
    photos = tmp_path / "photos"
    photos.mkdir()
    known = {}
    for f in frames:
        name = Path(f.image_path).name
        (photos / name).symlink_to(f.image_path)
        known[name] = f.world_from_cam
    centres = {n: T[:3, 3] for n, T in known.items()}
    a, b = max(
        itertools.combinations(sorted(centres), 2),
        key=lambda p: np.linalg.norm(centres[p[0]] - centres[p[1]]),
    )
    metres = float(np.linalg.norm(centres[a] - centres[b]))
    assert metres > 1.5
    summary = map_scene(
        MapConfig(
            input=photos, out=tmp_path / "map", sfm=SfmOptions(num_threads=1),
            known_distance=(a, b, metres),
        )
    )  # fmt: skip
    assert summary.meta["units"] == "metres"
    mapped = {f.name: f.world_from_cam for f in read_dataset(tmp_path / "map", "colmap")}
    assert a in mapped and b in mapped and len(mapped) >= 0.9 * PHOTOS
    fit = compare_poses(mapped, known)
    assert fit.similarity.scale == pytest.approx(1.0, abs=0.02)
    assert np.median(fit.centre_error_N) < 0.10  # the map itself is sound
