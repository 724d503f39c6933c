import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from reloc_cli import geometry as g

finite = st.floats(-10, 10, allow_nan=False, allow_infinity=False)
quats = st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4).filter(
    lambda q: np.linalg.norm(q) > 0.1
)


def random_rigid(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return g.rigid(g.quat_wxyz_to_matrix(q), rng.normal(size=3))


@given(quats)
def test_quaternion_round_trip(q):
    R = g.quat_wxyz_to_matrix(np.array(q))
    assert g.rotation_deviation(R) < 1e-9
    q2 = g.matrix_to_quat_wxyz(R)
    assert q2[0] >= 0
    np.testing.assert_allclose(g.quat_wxyz_to_matrix(q2), R, atol=1e-9)
    qn = np.array(q) / np.linalg.norm(q)
    assert min(np.abs(q2 - qn).max(), np.abs(q2 + qn).max()) < 1e-9


def test_quaternion_order_is_w_first():
    # 90 degrees about z: w = cos(45), z = sin(45)
    R = g.quat_wxyz_to_matrix(np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]))
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-12)


@settings(max_examples=50)
@given(st.integers(0, 2**31 - 1))
def test_invert_and_compose(seed):
    rng = np.random.default_rng(seed)
    a_from_b = random_rigid(rng)
    np.testing.assert_allclose(a_from_b @ g.invert_rigid(a_from_b), np.eye(4), atol=1e-9)
    pts = rng.normal(size=(5, 3))
    back = g.transform_points(g.invert_rigid(a_from_b), g.transform_points(a_from_b, pts))
    np.testing.assert_allclose(back, pts, atol=1e-9)


@settings(max_examples=50)
@given(st.integers(0, 2**31 - 1))
def test_project_unproject_round_trip_full_K(seed):
    rng = np.random.default_rng(seed)
    K = np.array([[500.0, 0.0, 300.3], [0.0, 480.0, 170.9], [0.0, 0.0, 1.0]])
    cam_from_world = random_rigid(rng)
    uv = rng.uniform([0, 0], [640, 480], size=(20, 2))
    depth = rng.uniform(0.2, 8.0, size=20)
    pts_world = g.transform_points(g.invert_rigid(cam_from_world), g.unproject(K, uv, depth))
    uv2, z = g.project(K, cam_from_world, pts_world)
    np.testing.assert_allclose(uv2, uv, atol=1e-7)
    np.testing.assert_allclose(z, depth, atol=1e-9)


def test_camera_axes_are_opencv():
    K = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    uv, z = g.project(K, np.eye(4), np.array([[1.0, 0, 2], [0, 1.0, 2]]))
    assert z[0] > 0  # z forward
    assert uv[0, 0] > 50  # +x is right
    assert uv[1, 1] > 40  # +y is down


def test_checked_rigid_accepts_seven_scenes_precision_and_rejects_garbage():
    R = g.quat_wxyz_to_matrix(np.array([0.9, 0.1, -0.2, 0.3])) * 0.99993  # det ~0.9998
    T = g.checked_rigid(g.rigid(R, [1, 2, 3]))
    assert g.rotation_deviation(T[:3, :3]) < 1e-12
    with pytest.raises(ValueError, match="not a rotation"):
        g.checked_rigid(g.rigid(R * 1.5, [0, 0, 0]))
    bad = np.eye(4)
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        g.checked_rigid(bad)
    bad = np.eye(4)
    bad[3, 0] = 1
    with pytest.raises(ValueError, match="last row"):
        g.checked_rigid(bad)


@settings(max_examples=50)
@given(st.integers(0, 2**31 - 1), st.floats(0.0, 179.0), finite, finite, finite)
def test_pose_errors_recover_known_offsets(seed, angle_deg, dx, dy, dz):
    rng = np.random.default_rng(seed)
    gt_world_from_cam = random_rigid(rng)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    half = np.radians(angle_deg) / 2
    dR = g.quat_wxyz_to_matrix(np.concatenate([[np.cos(half)], np.sin(half) * axis]))
    est_world_from_cam = gt_world_from_cam.copy()
    est_world_from_cam[:3, :3] = gt_world_from_cam[:3, :3] @ dR
    est_world_from_cam[:3, 3] += [dx, dy, dz]
    t_err, r_err = g.pose_errors(
        g.invert_rigid(est_world_from_cam), g.invert_rigid(gt_world_from_cam)
    )
    assert t_err == pytest.approx(np.linalg.norm([dx, dy, dz]), abs=1e-6)
    assert r_err == pytest.approx(angle_deg, abs=1e-5)


def test_scale_intrinsics_keeps_pixel_centres():
    K = np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]])
    K2 = g.scale_intrinsics(K, 0.5)
    # the image centre stays the image centre: 640x480 centre 319.5 -> 320x240 centre 159.5
    assert K2[0, 2] == pytest.approx(159.5)
    assert K2[1, 2] == pytest.approx(119.5)
    assert K2[0, 0] == pytest.approx(262.5)
