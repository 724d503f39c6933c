"""`reloc map`'s image import when resumed after a kill: one camera per prior.

A run killed while COLMAP imports the frames leaves some of them in the database.
The resumed run must add the rest to the camera those already hold; a second
camera would get a focal of its own in bundle adjustment (CI once mapped the
synthetic loop with two cameras this way: 10 cm median error instead of 0.7 cm).
"""

from __future__ import annotations

import cv2
import numpy as np
import pycolmap
import pytest

from reloc_cli.errors import InputError
from reloc_cli.mapping import sfm

NAMES = [f"frame-{i:06d}.png" for i in range(5)]


@pytest.fixture
def frames(tmp_path):
    rng = np.random.default_rng(0)
    for name in NAMES:
        cv2.imwrite(str(tmp_path / name), rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
    return tmp_path


def _prior(names, focal=80.0):
    return sfm.CameraPrior(tuple(names), 64, 48, focal, False)


def _cameras(db_path):
    db = pycolmap.Database.open(db_path)
    try:
        images = {im.name: int(im.camera_id) for im in db.read_all_images()}
        cameras = {int(c.camera_id): list(c.params) for c in db.read_all_cameras()}
        return images, cameras
    finally:
        db.close()


def test_a_resumed_import_keeps_one_camera(frames):
    db_path = frames / "database.db"
    sfm.import_images(db_path, frames, [_prior(NAMES[:2])], "SIMPLE_RADIAL")  # killed here
    sfm.import_images(db_path, frames, [_prior(NAMES)], "SIMPLE_RADIAL")
    images, cameras = _cameras(db_path)
    assert sorted(images) == NAMES
    assert len(set(images.values())) == 1 and len(cameras) == 1
    assert cameras[images[NAMES[0]]][0] == pytest.approx(80.0)


def test_two_priors_get_two_cameras_and_a_rerun_adds_nothing(frames):
    db_path = frames / "database.db"
    priors = [_prior(NAMES[:3], 80.0), _prior(NAMES[3:], 90.0)]
    sfm.import_images(db_path, frames, priors, "SIMPLE_RADIAL")
    sfm.import_images(db_path, frames, priors, "SIMPLE_RADIAL")
    images, cameras = _cameras(db_path)
    assert len(images) == len(NAMES) and len(cameras) == 2
    assert images[NAMES[0]] == images[NAMES[2]] != images[NAMES[3]] == images[NAMES[4]]
    assert cameras[images[NAMES[3]]][0] == pytest.approx(90.0)


def test_a_prior_spread_over_two_cameras_is_refused(frames):
    db_path = frames / "database.db"
    sfm.import_images(db_path, frames, [_prior(NAMES[:1]), _prior(NAMES[1:2])], "SIMPLE_RADIAL")
    with pytest.raises(InputError, match=r"database\.db"):
        sfm.import_images(db_path, frames, [_prior(NAMES)], "SIMPLE_RADIAL")
