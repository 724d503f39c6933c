"""The synthetic scene renderer: exact geometry, the written layout, determinism, the CLI."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from reloc_cli import geometry as g
from reloc_cli.cli.app import app
from reloc_cli.errors import ConfigError
from reloc_cli.synth import writer as synth_writer
from reloc_cli.synth.config import SynthConfig, intrinsics
from reloc_cli.synth.render import build_scene, render_frame
from reloc_cli.synth.writer import plan_sequences, render_dataset, view_statistics

SMALL = SynthConfig(
    width=160, height=120, frames_per_sequence=24, train_sequences=2, test_sequences=1, seed=3
)


@pytest.fixture(scope="module")
def scene():
    return build_scene(SMALL)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, scene) -> Path:
    out = tmp_path_factory.mktemp("synth") / "scene"
    return render_dataset(out, SMALL, scene=scene)


def read_frame(root: Path, seq: str, index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    stem = root / seq / f"frame-{index:06d}"
    bgr = cv2.imread(f"{stem}.color.png", cv2.IMREAD_COLOR)
    depth = cv2.imread(f"{stem}.depth.png", cv2.IMREAD_UNCHANGED)
    world_from_cam = np.loadtxt(f"{stem}.pose.txt")
    return bgr[..., ::-1], depth, world_from_cam


def reprojection_errors(
    depth_a_m: np.ndarray,
    world_from_cam_a: np.ndarray,
    depth_b_m: np.ndarray,
    world_from_cam_b: np.ndarray,
    K: np.ndarray,
) -> np.ndarray:
    """|z in b - depth of b at the projection| for a's pixels seen unoccluded by b (metres).

    b's depth is interpolated bilinearly in inverse depth (exact on a plane) and
    only where its four neighbours agree within 3 cm (not across an occlusion edge).
    """
    h, w = depth_a_m.shape
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    uv_a = np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64)
    points_world = g.transform_points(world_from_cam_a, g.unproject(K, uv_a, depth_a_m.ravel()))
    uv_b, z_b = g.project(K, g.invert_rigid(world_from_cam_b), points_world)
    inside = (z_b > 0) & np.all(uv_b >= 0, axis=1) & (uv_b[:, 0] <= w - 1) & (uv_b[:, 1] <= h - 1)
    uv_b, z_b = uv_b[inside], z_b[inside]
    x0 = np.minimum(np.floor(uv_b[:, 0]).astype(int), w - 2)
    y0 = np.minimum(np.floor(uv_b[:, 1]).astype(int), h - 2)
    fx, fy = uv_b[:, 0] - x0, uv_b[:, 1] - y0
    corners = np.stack(
        [
            depth_b_m[y0, x0],
            depth_b_m[y0, x0 + 1],
            depth_b_m[y0 + 1, x0],
            depth_b_m[y0 + 1, x0 + 1],
        ],
        axis=1,
    )
    agree = corners.max(axis=1) - corners.min(axis=1) < 0.03
    inv = 1.0 / corners
    inv_b = (inv[:, 0] * (1 - fx) + inv[:, 1] * fx) * (1 - fy) + (
        inv[:, 2] * (1 - fx) + inv[:, 3] * fx
    ) * fy
    return np.abs(1.0 / inv_b - z_b)[agree]


def test_depth_reprojects_onto_the_next_frames_depth(dataset):
    K = np.loadtxt(dataset / "intrinsics.txt")
    for seq, a, b in (("seq-01", 0, 1), ("seq-02", 5, 6), ("seq-03", 10, 11)):
        _, depth_a, world_from_cam_a = read_frame(dataset, seq, a)
        _, depth_b, world_from_cam_b = read_frame(dataset, seq, b)
        err = reprojection_errors(
            depth_a / 1000.0, world_from_cam_a, depth_b / 1000.0, world_from_cam_b, K
        )
        assert err.size > 0.2 * depth_a.size, f"{seq}: too little overlap"
        assert np.median(err) < 1e-3, f"{seq} {a}->{b}: median {np.median(err) * 1000:.2f} mm"


def test_full_intrinsics_render_exactly(scene):
    """fx != fy and an off-centre principal point: exact float depth reprojects to ~0."""
    K = np.array([[150.0, 0.0, 70.3], [0.0, 141.0, 66.8], [0.0, 0.0, 1.0]])
    poses = plan_sequences(SMALL)[0].world_from_cam_F44
    a, b = poses[3], poses[4]
    _, depth_a = render_frame(scene, a, K, 150, 110)
    _, depth_b = render_frame(scene, b, K, 150, 110)
    assert depth_a.shape == (110, 150) and depth_a.dtype == np.float32
    err = reprojection_errors(depth_a.astype(np.float64), a, depth_b.astype(np.float64), b, K)
    assert err.size > 0.2 * depth_a.size
    assert np.median(err) < 1e-4


def test_depth_along_a_ray_matches_the_room_walls(dataset):
    """Depth, pose and K conventions agree with an independent ray-room intersection.

    The ray through a pixel is K^-1 [u, v, 1] in OpenCV camera axes; its exit from
    the room box gives the wall depth. Boxes can only be nearer, and many frames
    see a wall at that pixel, where the two must agree to the millimetre.
    """
    K = np.loadtxt(dataset / "intrinsics.txt")
    room = np.array([4.0, 3.5, 2.6])
    matches = 0
    frames = 0
    for seq in ("seq-01", "seq-02", "seq-03"):
        for i in range(0, 24, 3):
            _, depth_mm, world_from_cam = read_frame(dataset, seq, i)
            for u, v in ((80, 60), (20, 100), (140, 15)):
                d_world = world_from_cam[:3, :3] @ np.linalg.solve(K, [u, v, 1.0])
                c = world_from_cam[:3, 3]
                with np.errstate(divide="ignore"):
                    t_exit = np.min(np.where(d_world > 0, room - c, -c) / d_world)
                depth = depth_mm[v, u] / 1000.0
                assert 0.0 < depth <= t_exit + 1e-3
                matches += abs(depth - t_exit) < 1e-3
                frames += 1
    assert matches > 0.4 * frames


def test_written_layout(dataset):
    for name in ("TrainSplit.txt", "TestSplit.txt", "intrinsics.txt", "synth.json"):
        assert (dataset / name).is_file()
    assert (dataset / "TrainSplit.txt").read_text().split() == ["sequence1", "sequence2"]
    assert (dataset / "TestSplit.txt").read_text().split() == ["sequence3"]
    K = np.loadtxt(dataset / "intrinsics.txt")
    np.testing.assert_array_equal(K, intrinsics(SMALL))
    assert K[0, 0] == K[1, 1] == 525.0 * 160 / 640
    assert (K[0, 2], K[1, 2]) == (79.5, 59.5)
    for seq in ("seq-01", "seq-02", "seq-03"):
        files = sorted(p.name for p in (dataset / seq).iterdir())
        assert len(files) == 3 * 24
        assert files[:3] == [
            "frame-000000.color.png",
            "frame-000000.depth.png",
            "frame-000000.pose.txt",
        ]
    rgb, depth, world_from_cam = read_frame(dataset, "seq-02", 7)
    assert rgb.shape == (120, 160, 3) and rgb.std() > 10
    assert depth.dtype == np.uint16 and depth.shape == (120, 160)
    assert depth.min() > 300 and depth.max() < 6000  # millimetres, a surface everywhere
    np.testing.assert_allclose(g.checked_rigid(world_from_cam), world_from_cam, atol=1e-12)
    # Written at full precision: the file holds exactly the planned pose.
    np.testing.assert_array_equal(world_from_cam, plan_sequences(SMALL)[1].world_from_cam_F44[7])


def test_the_7scenes_reader_reads_it(dataset):
    from reloc_cli.data.read import read_dataset

    frames = read_dataset(dataset)
    assert len(frames) == 3 * 24
    assert {f.sequence: f.split for f in frames} == {
        "seq-01": "train",
        "seq-02": "train",
        "seq-03": "test",
    }
    frame = next(f for f in frames if f.name == "seq-03/frame-000005")
    np.testing.assert_array_equal(frame.K, intrinsics(SMALL))
    assert (frame.width, frame.height) == (160, 120)
    assert frame.depth_registered and frame.depth_scale == 1000.0
    assert frame.depth_path == dataset.resolve() / "seq-03" / "frame-000005.depth.png"
    np.testing.assert_allclose(
        frame.world_from_cam, plan_sequences(SMALL)[2].world_from_cam_F44[5], atol=1e-12
    )


def test_opencv_camera_axes(dataset):
    K = np.loadtxt(dataset / "intrinsics.txt")
    for i in (0, 8, 16):
        _, depth_mm, world_from_cam = read_frame(dataset, "seq-01", i)
        cam_from_world = g.invert_rigid(world_from_cam)
        ahead = world_from_cam[:3, 3] + 0.7 * world_from_cam[:3, 2]  # 0.7 m along camera +z
        uv, z = g.project(K, cam_from_world, ahead[None])
        assert z[0] == pytest.approx(0.7)
        np.testing.assert_allclose(uv[0], K[:2, 2], atol=1e-9)
        # World z is up and the camera is roughly upright: image y points down.
        assert world_from_cam[:3, 1] @ [0.0, 0.0, 1.0] < -0.7
        h, w = depth_mm.shape
        uv_all = np.stack(np.meshgrid(np.arange(w), np.arange(h)), axis=-1).reshape(-1, 2)
        pts = g.transform_points(world_from_cam, g.unproject(K, uv_all, depth_mm.ravel() / 1000.0))
        z_rows = pts[:, 2].reshape(h, w)
        assert z_rows[-10:].mean() < z_rows[:10].mean()


def test_same_seed_same_bytes_other_seed_differs(tmp_path):
    config = replace(
        SMALL, width=96, height=72, frames_per_sequence=2, train_sequences=1, test_sequences=1
    )
    a = render_dataset(tmp_path / "a", config)
    b = render_dataset(tmp_path / "b", config)
    c = render_dataset(tmp_path / "c", replace(config, seed=4))
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert len(files) == 2 * 2 * 3 + 4
    assert files == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    for rel in files:
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    for rel in ("seq-01/frame-000000.color.png", "seq-01/frame-000000.pose.txt"):
        assert (a / rel).read_bytes() != (c / rel).read_bytes()


def test_textures_are_not_repetitive(scene, dataset):
    """No two 8x8 cells of a view are near-identical, and almost all carry texture."""
    rgb, _, _ = read_frame(dataset, "seq-01", 4)
    cells = rgb.reshape(15, 8, 20, 8, 3).transpose(0, 2, 1, 3, 4).reshape(300, -1).astype(float)
    grey_std = cells.reshape(300, 64, 3).mean(axis=2).std(axis=1)
    assert np.mean(grey_std > 4.0) > 0.9
    rms = np.sqrt(((cells[:, None] - cells[None]) ** 2).mean(axis=2))
    off_diagonal = rms[~np.eye(300, dtype=bool)]
    assert off_diagonal.min() > 3.0

    # Level-0 texels: 16x16 patches from many places of many surfaces all differ.
    atlas = scene.atlas
    surfaces = scene.layout.surfaces
    patches = []
    for s in np.flatnonzero(~surfaces.hidden_S):
        w, h = int(atlas.last_x_SL[s, 0]) + 1, int(atlas.last_y_SL[s, 0]) + 1
        ox, oy = int(atlas.origin_x_SL[s, 0]), int(atlas.origin_y_SL[s, 0])
        for x in range(0, w - 16, 40):
            for y in range(0, h - 16, 40):
                patches.append(atlas.image_HW3[oy + y : oy + y + 16, ox + x : ox + x + 16])
    patches = np.array(patches, dtype=np.float32).reshape(len(patches), -1)
    assert len(patches) > 100
    gram = patches @ patches.T
    sq = np.diag(gram)
    dist_sq = (sq[:, None] + sq[None] - 2 * gram) / patches.shape[1]
    np.fill_diagonal(dist_sq, np.inf)
    assert np.sqrt(max(dist_sq.min(), 0.0)) > 5.0


def test_test_views_are_near_training_views():
    stats = view_statistics(plan_sequences(SynthConfig()))
    assert 0.02 <= stats["step_m"]["median"] <= 0.05
    assert stats["test_to_nearest_train_m"]["median"] < 0.2
    assert stats["test_to_nearest_train_m"]["p90"] < 0.35
    assert stats["test_to_nearest_train_deg"]["median"] < 10.0


def test_interrupted_render_leaves_nothing(tmp_path, scene, monkeypatch):
    calls = []

    def failing_render(*args, **kwargs):
        calls.append(1)
        if len(calls) > 3:
            raise KeyboardInterrupt
        return render_frame(*args, **kwargs)

    monkeypatch.setattr(synth_writer, "render_frame", failing_render)
    with pytest.raises(KeyboardInterrupt):
        render_dataset(tmp_path / "out", SMALL, scene=scene)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "kwargs",
    [
        {"width": 8},
        {"frames_per_sequence": 0},
        {"test_sequences": 0},
        {"room_size": (1.0, 3.0, 2.5)},
    ],
)
def test_bad_config_is_a_config_error(kwargs):
    with pytest.raises(ConfigError):
        SynthConfig(**kwargs)


CLI_SMALL = ["--frames", "2", "--train-sequences", "1", "--test-sequences", "1"]
CLI_SMALL += ["--width", "64", "--height", "48"]


def test_cli_renders_and_refuses_to_overwrite(tmp_path):
    runner = CliRunner()
    out = tmp_path / "scene"
    result = runner.invoke(app, ["synth", str(out), *CLI_SMALL])
    assert result.exit_code == 0, result.output
    assert "written to" in result.output
    assert (out / "seq-02" / "frame-000001.color.png").is_file()
    assert (out / "TestSplit.txt").read_text() == "sequence2\n"

    result = runner.invoke(app, ["synth", str(out), *CLI_SMALL, "--quiet"])
    assert result.exit_code != 0
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and "not empty" in lines[0] and "--overwrite" in lines[0]

    result = runner.invoke(app, ["synth", str(out), *CLI_SMALL, "--seed", "5", "--overwrite", "-q"])
    assert result.exit_code == 0, result.output
    assert result.output == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene"]


def test_cli_never_overwrites_a_folder_that_is_not_a_scene(tmp_path):
    (tmp_path / "notes.txt").write_text("keep me")
    result = CliRunner().invoke(app, ["synth", str(tmp_path), *CLI_SMALL, "--overwrite", "-q"])
    assert result.exit_code == 1
    assert "not a synthetic scene" in result.output
    assert (tmp_path / "notes.txt").read_text() == "keep me"


def test_cli_bad_option_is_one_line(tmp_path):
    result = CliRunner().invoke(app, ["synth", str(tmp_path / "s"), "--width", "4", "-q"])
    assert result.exit_code == 1
    assert len(result.output.strip().splitlines()) == 1 and "width" in result.output
