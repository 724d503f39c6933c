"""NVM_V3 parser on the real Aachen sample (3 cameras, 5 points)."""

from __future__ import annotations

import numpy as np
import pytest

from reloc_cli.data.nvm import read_nvm
from reloc_cli.errors import InputError
from reloc_cli.geometry import camera_center, invert_rigid, quat_wxyz_to_matrix


@pytest.fixture(scope="module")
def aachen(sample_data):
    return sample_data / "nvm-aachen" / "aachen_cvpr2018_db.nvm"


def test_aachen_cameras(aachen):
    model = read_nvm(aachen)
    assert model.image_names == ["db/1045.jpg", "db/4446.jpg", "db/1135.jpg"]
    np.testing.assert_array_equal(model.focals, [1084.59, 1556.98, 1103.40])
    assert model.cam_from_world.shape == (3, 4, 4)
    # Camera 0: `1084.59 -0.0305504 -0.212047 0.12058 0.969311 738.038 -6.17486 -41.8371`
    q = np.array([-0.0305504, -0.212047, 0.12058, 0.969311])
    np.testing.assert_allclose(model.cam_from_world[0][:3, :3], quat_wxyz_to_matrix(q), atol=1e-9)
    np.testing.assert_allclose(
        camera_center(invert_rigid(model.cam_from_world[0])),
        [738.038, -6.17486, -41.8371],
        atol=1e-9,
    )


def test_aachen_points_and_observations(aachen):
    model = read_nvm(aachen)
    assert model.points_xyz.shape == (5, 3)
    np.testing.assert_array_equal(model.points_xyz[0], [769.607, 14.6241, 19.7262])
    np.testing.assert_array_equal(model.points_xyz[4], [752.779, 27.644, 18.649])
    np.testing.assert_array_equal(model.obs_offsets, [0, 4, 8, 11, 14, 27])
    np.testing.assert_array_equal(model.obs_camera[:4], [1, 0, 0, 0])
    np.testing.assert_array_equal(model.obs_feature[:4], [333, 3358, 630, 96])
    np.testing.assert_array_equal(model.obs_xy[0], [980.898, 247.696])
    np.testing.assert_array_equal(model.obs_xy[-1], [1313.83, 237.805])
    assert model.obs_camera.dtype == np.int64 and len(model.obs_xy) == 27
    assert set(model.obs_camera[14:].tolist()) == {2}


def _nvm(tmp_path, body: str):
    path = tmp_path / "m.nvm"
    path.write_text(body)
    return path


CAMERA = "a.jpg 100 1 0 0 0 0 0 0 0 0"


@pytest.mark.parametrize(
    ("body", "line", "message"),
    [
        ("hello\n", 1, "not an NVM file"),
        ("NVM_V3_R9T\n1\n", 1, "unsupported NVM variant"),
        ("NVM_V3\n\nthree\n", 3, "number of cameras"),
        ("NVM_V3\n2\n" + CAMERA + "\n", None, "ends after 1 of 2 cameras"),
        ("NVM_V3\n1\na.jpg 100 1 0 0\n", 3, "camera line needs"),
        ("NVM_V3\n1\na.jpg 100 1 0 0 nan 0 0 0 0 0\n", 3, "NaN or inf"),
        ("NVM_V3\n1\na.jpg 100 2 0 0 0 0 0 0 0 0\n", 3, "norm"),
        ("NVM_V3\n1\n" + CAMERA + "\n1\n0 0 1 5 5 5 1 3 7 1.5 2.5\n", 5, "camera outside"),
        ("NVM_V3\n1\n" + CAMERA + "\n1\n0 0 1 5 5 5 2 0 7 1.5 2.5\n", 5, "point line needs"),
    ],
)
def test_bad_nvm(tmp_path, body, line, message):
    path = _nvm(tmp_path, body)
    with pytest.raises(InputError, match=message) as exc:
        read_nvm(path)
    assert exc.value.path == path and exc.value.line == line


def test_nvm_without_points(tmp_path):
    model = read_nvm(_nvm(tmp_path, "NVM_V3\n1\n" + CAMERA + "\n"))
    assert model.points_xyz.shape == (0, 3) and model.obs_offsets.tolist() == [0]
