"""`reloc map`'s own parts, without COLMAP: frame selection, the time-block split,
similarities (scale, alignment, gravity-up), the positions file, camera records."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from reloc_cli.errors import ConfigError, InputError
from reloc_cli.geometry import rotation_angle_deg
from reloc_cli.mapping import frame as F
from reloc_cli.mapping import select as S
from reloc_cli.mapping.camera import MapCamera, PinholeCamera, camera_for_size, undistort_rgb
from reloc_cli.mapping.split import block_test_positions


def _texture(seed: int, h: int = 240, w: int = 320) -> np.ndarray:
    rng = np.random.default_rng(seed)
    coarse = cv2.resize(
        rng.integers(0, 256, (h // 16, w // 16, 3), dtype=np.uint8),
        (w, h),
        interpolation=cv2.INTER_CUBIC,
    )
    fine = cv2.resize(
        rng.integers(0, 256, (h // 3, w // 3, 3), dtype=np.uint8),
        (w, h),
        interpolation=cv2.INTER_NEAREST,
    )
    return (0.5 * coarse + 0.5 * fine).astype(np.uint8)


def test_sharpness_falls_with_blur_and_blank_frames_are_found():
    image = _texture(0)
    sharp, blank = S.sharpness(image)
    blurred, _ = S.sharpness(cv2.GaussianBlur(image, (0, 0), 3))
    assert not blank and blurred < 0.2 * sharp
    assert S.sharpness(np.zeros_like(image))[1]
    assert S.sharpness(np.full_like(image, 200))[1]


def test_blur_is_judged_against_the_neighbouring_frames():
    # Sharpness drifts by 10x over the clip (the view changes); one frame in the
    # middle is at a third of its neighbours: only that one is blurred.
    values = np.geomspace(1000, 100, 40)
    values[20] /= 3
    mask = S.blurred_mask(values, 0.5)
    assert mask.tolist() == [i == 20 for i in range(40)]
    assert not S.blurred_mask(values, 0.0).any()  # ratio 0: off


def test_duplicates_are_frames_that_did_not_move():
    base = _texture(1, 480, 640)
    still = S.thumbnail(base)
    moved = S.thumbnail(np.roll(base, 24, axis=1))  # 24 of 640 px: 3% of the diagonal / 0.8
    assert S.image_motion(still, still) < 0.002
    assert S.image_motion(still, moved) > 0.02
    flat = np.full_like(still, 90)
    assert S.image_motion(flat, still) is None  # nothing to track: motion unknown


def test_choose_counts_each_rejection():
    base = _texture(2, 240, 320)
    frames = []
    for k in range(12):
        image = np.roll(base, 12 * k, axis=1)
        if k == 3:
            image = np.zeros_like(base)  # blank
        if k == 6:
            image = cv2.GaussianBlur(image, (0, 0), 4)  # blurred
        if k == 9:
            image = np.roll(base, 12 * 8, axis=1)  # no motion since frame 8
        value, blank = S.sharpness(image)
        frames.append(S.Candidate(k, k / 10, value, blank, S.thumbnail(image)))
    fixed_rate = S.SelectionOptions(every=1, max_frames=None)  # no motion-driven choice
    kept, counts = S.choose(frames, fixed_rate)
    assert [frames[i].index for i in kept] == [0, 1, 2, 4, 5, 7, 8, 10, 11]
    assert (counts.blank, counts.blurred, counts.duplicates, counts.kept) == (1, 1, 1, 9)
    kept, counts = S.choose(frames, S.SelectionOptions(every=1, max_frames=4))
    assert [frames[i].index for i in kept] == [0, 4, 7, 11]  # evenly over the 9 kept
    assert counts.thinned == 5


def test_frames_are_chosen_by_motion_and_overlap():
    """A pan over a wide texture, slow (2 px a frame) for 60 frames, then fast (16 px):
    with the default (no --fps or --every) the kept frames are sparse where the camera
    crawls and dense where it moves, and each overlaps the previous kept one by about
    --keep-overlap (a fixed rate would keep the same number in both stretches)."""
    wide = _texture(3, 240, 2400)
    x, positions = 0, []
    for k in range(100):
        positions.append(x)
        x += 2 if k < 60 else 16
    frames = []
    for k, x in enumerate(positions):
        image = np.ascontiguousarray(wide[:, x : x + 320])
        value, blank = S.sharpness(image)
        frames.append(S.Candidate(k, k / 10, value, blank, S.thumbnail(image)))
    options = S.SelectionOptions(max_frames=None, keep_overlap=0.7)
    kept, counts = S.choose(frames, options)
    shifts = np.diff([positions[i] for i in kept])
    assert shifts.max() <= 0.3 * 320 + 16  # never past the overlap (by one step at most)
    assert shifts[:-1].min() >= 0.3 * 320 * 0.5  # nor one that barely moved (but the last)
    assert kept[-1] == len(frames) - 1  # the recording's last frame is kept
    slow = sum(1 for i in kept if i < 60)
    fast = sum(1 for i in kept if i >= 60)
    assert fast > 2 * slow  # 40 fast frames move 640 px, 60 slow ones 120
    assert counts.duplicates == len(frames) - len(kept) and counts.kept == len(kept)
    fixed = S.choose(frames, S.SelectionOptions(every=1, max_frames=None, min_motion=0))[0]
    assert len(fixed) == len(frames)


def test_sampling_intervals():
    every = S.SelectionOptions(every=5)
    assert [S.interval_of(i, 0.0, every) for i in (0, 4, 5, 9, 10)] == [0, 0, 1, 1, 2]
    fps = S.SelectionOptions(fps=2.0)
    assert [S.interval_of(0, t, fps) for t in (0.0, 0.49, 0.5, 1.2)] == [0, 0, 1, 2]
    default = S.SelectionOptions()  # candidates: the sharpest of each 1/10 s
    assert [S.interval_of(0, t, default) for t in (0.0, 0.09, 0.1, 0.25)] == [0, 0, 1, 2]
    assert [S.interval_of(i, 0.0, default, timed=False) for i in (0, 1, 2)] == [0, 1, 2]


def test_test_split_comes_in_blocks_away_from_the_ends():
    tests = block_test_positions(200, 0.125, 4)
    assert len(tests) == 25
    runs = np.split(tests, np.where(np.diff(tests) > 1)[0] + 1)
    assert len(runs) == 4 and all(len(r) in (6, 7) for r in runs)
    assert 0 not in tests and 199 not in tests
    assert block_test_positions(10, 0.125, 4) == [4]  # one frame, one block
    assert block_test_positions(1) == []
    with pytest.raises(ConfigError, match="test-fraction"):
        block_test_positions(10, 1.5)


def _random_rotation(rng) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def _poses(rng, n: int) -> dict[str, np.ndarray]:
    out = {}
    for i in range(n):
        T = np.eye(4)
        T[:3, :3] = _random_rotation(rng)
        T[:3, 3] = rng.uniform(-2, 2, 3)
        out[f"im{i:02d}.png"] = T
    return out


def test_compare_poses_undoes_a_similarity():
    rng = np.random.default_rng(0)
    known = _poses(rng, 10)
    sim = F.Similarity(0.37, _random_rotation(rng), np.array([1.0, -2.0, 0.5]))
    inverse_scale, inverse_R = 1 / sim.scale, sim.R.T
    mapped = {}
    for name, T in known.items():
        M = np.eye(4)
        M[:3, :3] = inverse_R @ T[:3, :3]
        M[:3, 3] = inverse_scale * inverse_R @ (T[:3, 3] - sim.t)
        mapped[name] = M
    result = F.compare_poses(mapped, known)
    assert result.similarity.scale == pytest.approx(sim.scale, rel=1e-9)
    assert result.centre_error_N.max() < 1e-9
    assert result.rotation_error_deg_N.max() < 1e-6


def test_alignment_from_a_positions_file(tmp_path):
    rng = np.random.default_rng(1)
    map_centres = {f"a{i}.jpg": rng.uniform(-1, 1, 3) for i in range(6)}
    truth = F.Similarity(2.5, _random_rotation(rng), np.array([3.0, 0.0, -1.0]))
    lines = [
        f"a{i} {' '.join(map(str, truth.apply(c[None])[0]))}"
        for i, c in enumerate(map_centres.values())
    ]
    path = tmp_path / "positions.txt"
    path.write_text("# name x y z\n" + "\n".join(lines[:4]) + "\n")  # names without extension
    sim, residuals = F.fit_alignment(map_centres, F.read_positions(path), path)
    assert sim.scale == pytest.approx(2.5)
    assert residuals["images"] == 4 and residuals["max_m"] < 1e-9
    path.write_text(lines[0] + "\n" + lines[1] + "\n")
    with pytest.raises(InputError, match=r"2 of the 2 images .* at least 3"):
        F.fit_alignment(map_centres, F.read_positions(path), path)
    path.write_text("a0 1 2\n")
    with pytest.raises(InputError, match=r"positions.txt:1: expected 'NAME X Y Z'"):
        F.read_positions(path)


def test_positions_from_a_pose_file(tmp_path):
    path = tmp_path / "poses.txt"
    path.write_text("x.png 1 0 0 0 1 2 3 100 5.0 ok\n")  # cam_from_world: identity R, t=(1,2,3)
    assert F.read_positions(path)["x.png"].tolist() == [-1.0, -2.0, -3.0]


def test_known_distance_and_gravity_up():
    centres = {"a.png": np.zeros(3), "b.png": np.array([0.0, 3.0, 4.0])}
    assert F.known_distance_scale(centres, "a.png", "b", 10.0) == pytest.approx(2.0)
    with pytest.raises(ConfigError, match=r"'c\.png' is not registered"):
        F.known_distance_scale(centres, "a.png", "c.png", 1.0)
    # Cameras level (OpenCV y down) in a world whose up is -y: gravity-up makes it +z.
    rng = np.random.default_rng(2)
    R_wc = []
    for yaw in rng.uniform(0, 2 * np.pi, 8):
        c, s = np.cos(yaw), np.sin(yaw)
        R_wc.append(np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]))  # about world y
    up = F.gravity_up(np.array(R_wc), rng.normal(size=(8, 3)))
    camera_up = up.R @ (np.array(R_wc)[0] @ [0.0, -1.0, 0.0])
    assert camera_up == pytest.approx([0, 0, 1], abs=1e-9)
    assert rotation_angle_deg(up.R) == pytest.approx(90.0)


def test_similarity_composition():
    rng = np.random.default_rng(3)
    a = F.Similarity(2.0, _random_rotation(rng), rng.normal(size=3))
    b = F.Similarity(0.5, _random_rotation(rng), rng.normal(size=3))
    x = rng.normal(size=(5, 3))
    assert a.then(b).apply(x) == pytest.approx(b.apply(a.apply(x)))


def test_map_camera_round_trip_and_query_undistortion():
    import pycolmap

    distorted = pycolmap.Camera.create_from_model_name(1, "SIMPLE_RADIAL", 300.0, 320, 240)
    distorted.params = [300.0, 160.0, 120.0, -0.08]
    undistorted = pycolmap.undistort_camera(pycolmap.UndistortCameraOptions(), distorted)
    from reloc_cli.mapping.camera import pinhole_of

    camera = MapCamera(
        1, "SIMPLE_RADIAL", 320, 240, tuple(distorted.params), pinhole_of(undistorted), 5
    )
    assert MapCamera.from_dict(camera.to_dict()) == camera
    rgb = cv2.cvtColor(_texture(4), cv2.COLOR_BGR2RGB)
    out = undistort_rgb(camera, rgb)
    assert out.shape == (camera.undistorted.height, camera.undistorted.width, 3)
    # A pixel of the undistorted image shows what the distorted camera saw along its ray.
    K = camera.undistorted.K
    u, v = 40.0, 30.0
    ray = np.linalg.inv(K) @ [u, v, 1.0]
    xy = distorted.img_from_cam(np.array([ray])) - 0.5  # COLMAP pixels -> ours
    x, y = np.round(xy[0]).astype(int)
    assert np.abs(out[int(v), int(u)].astype(int) - rgb[y, x].astype(int)).max() < 40
    assert camera.undistorted.K[0, 2] == pytest.approx(camera.undistorted.params[2] - 0.5)
    with pytest.raises(InputError, match="image is 640x480 but the map's camera is 320x240"):
        camera_for_size([camera], 640, 480, "q.png")
    two = [
        camera,
        MapCamera(2, "SIMPLE_RADIAL", 320, 240, camera.params, PinholeCamera(1, 1, (1, 1, 0, 0))),
    ]
    with pytest.raises(InputError, match="2 cameras of size 320x240"):
        camera_for_size(two, 320, 240, "q.png")


def test_a_known_calibration_from_K_or_a_file(tmp_path):
    from reloc_cli.mapping.camera import read_calibration
    from reloc_cli.mapping.config import MapConfig

    three = tmp_path / "K.txt"
    three.write_text("495.5 0 269.5\n0 495.4 169.2\n0 0 1\n")
    assert read_calibration(three) == (495.5, 495.4, 269.5, 169.2)
    one = tmp_path / "k1.txt"
    one.write_text("# fx fy cx cy\n495.5, 495.4, 269.5, 169.2\n")
    assert read_calibration(one) == (495.5, 495.4, 269.5, 169.2)
    bad = tmp_path / "bad.txt"
    bad.write_text("495.5 1 269.5\n0 495.4 169.2\n0 0 1\n")
    with pytest.raises(InputError, match="fx 0 cx"):
        read_calibration(bad)
    bad.write_text("1 2 3\n")
    with pytest.raises(InputError, match="3x3 K"):
        read_calibration(bad)
    config = MapConfig(input=tmp_path, out=tmp_path / "o", intrinsics="495.5,495.4,269.5,169.2")
    assert config.known_calibration and not config.sfm.refine_focal
    assert MapConfig(input=tmp_path, out=tmp_path / "o", calibration=three).known_calibration
    with pytest.raises(ConfigError, match="one of --focal, --K and --calibration"):
        MapConfig(input=tmp_path, out=tmp_path / "o", focal=500.0, intrinsics=(1, 1, 1, 1))
    with pytest.raises(InputError, match="calibration file not found"):
        MapConfig(input=tmp_path, out=tmp_path / "o", calibration=tmp_path / "none.txt")


def test_the_checks_measure_pairs_groups_and_scale_jumps():
    from reloc_cli.mapping import checks as C

    rng = np.random.default_rng(0)
    X = rng.uniform([-1, -1, 3], [1, 1, 5], (50, 3))
    b_from_a = np.eye(4)
    b_from_a[:3, :3] = cv2.Rodrigues(np.array([0.0, 0.1, 0.0]))[0]
    b_from_a[:3, 3] = [0.3, 0.0, 0.05]
    Xb = X @ b_from_a[:3, :3].T + b_from_a[:3, 3]
    rays_a, rays_b = X[:, :2] / X[:, 2:], Xb[:, :2] / Xb[:, 2:]
    assert C.sampson_px(rays_a, rays_b, b_from_a, 500.0).max() < 1e-6
    wrong = b_from_a.copy()
    wrong[:3, 3] = [0.0, 0.3, 0.05]  # the right length, the wrong direction
    assert np.median(C.sampson_px(rays_a, rays_b, wrong, 500.0)) > 5.0
    assert C._groups([1, 2, 3, 4, 5], [(1, 2), (2, 3), (4, 5)]) == [3, 2]
    line = [np.array([0.1 * i, 0.0, 0.0]) for i in range(20)]
    assert max(C.quarter_steps(line)) == pytest.approx(0.1)
    jump = line[:15] + [line[14] + [0.01 * k, 0, 0] for k in range(1, 6)]
    steps = C.quarter_steps(jump)
    assert max(steps) > C.STEP_RATIO * min(steps)  # the last quarter moves 10x less


def test_retrieval_finds_the_images_that_share_words():
    from reloc_cli.mapping.retrieval import most_similar

    rng = np.random.default_rng(0)
    places = [rng.integers(0, 255, (300, 128)).astype(np.uint8) for _ in range(4)]
    images = []  # two images of each place, each with half its descriptors and noise
    for place in places:
        for _ in range(2):
            keep = place[rng.permutation(300)[:150]].astype(int)
            images.append(np.clip(keep + rng.integers(-3, 4, keep.shape), 0, 255).astype(np.uint8))
    best = most_similar(images, 1)
    assert [row[0] for row in best] == [1, 0, 3, 2, 5, 4, 7, 6]
    queries = most_similar(images, 2, query_descriptors=[images[4]])
    assert set(queries[0]) == {4, 5}
