"""`reloc export`: each pose format read back (pycolmap or our reader) gives the same poses,
and the PLY's confidence filter keeps exactly the final poses' inliers."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pycolmap
import pytest
from typer.testing import CliRunner

from helpers.report_world import FAILING, OPTIONS, World, build_world
from helpers.stand_in_model import network_input
from reloc_cli import geometry as g
from reloc_cli.cli.app import app
from reloc_cli.cli.common import Loaders
from reloc_cli.errors import ConfigError
from reloc_cli.export.ply import read_ply, write_ply
from reloc_cli.export.points import predict_scene_points, select_frames
from reloc_cli.export.poses import (
    ExportFrame,
    export_frames,
    read_7scenes_poses,
    read_ace_poses,
    read_nerfstudio,
    write_poses,
)
from reloc_cli.localization.pose_file import PoseRecord, read_pose_file


def random_frames(tmp_path: Path, n: int = 5, seed: int = 0) -> list[ExportFrame]:
    """Posed frames with off-centre principal points, two image sizes, real image files."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        T = g.rigid(g.quat_wxyz_to_matrix(rng.normal(size=4)), rng.normal(size=3) * 2)
        w, h = (320, 240) if i % 2 else (640, 480)
        K = np.array([[300.0 + i, 0, w / 2 - 3.25], [0, 310.0 - i, h / 2 + 1.5], [0, 0, 1]])
        image = tmp_path / "images" / f"seq-0{i % 2}" / f"frame-{i:06d}.png"
        image.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(image), np.zeros((h, w, 3), np.uint8))
        name = f"seq-0{i % 2}/frame-{i:06d}"
        out.append(ExportFrame(name, T, K, w, h, image, 100 + i, 0.01 * i, 0.5 * i))
    return out


def test_colmap_round_trip_through_pycolmap(tmp_path: Path) -> None:
    frames = random_frames(tmp_path)
    written = write_poses("colmap", frames, tmp_path / "model")
    assert [p.name for p in written] == ["cameras.txt", "images.txt", "points3D.txt"]
    rec = pycolmap.Reconstruction(str(tmp_path / "model"))
    assert len(rec.images) == len(frames) and len(rec.cameras) == len(frames)  # K differ
    by_name = {im.name: im for im in rec.images.values()}
    for f in frames:
        im = by_name[f.name + ".png"]  # the image path relative to the images' folder
        rigid = im.cam_from_world() if callable(im.cam_from_world) else im.cam_from_world
        np.testing.assert_allclose(rigid.matrix(), f.cam_from_world[:3], atol=1e-12)
        cam = rec.cameras[im.camera_id]
        assert cam.model.name == "PINHOLE" and (cam.width, cam.height) == (f.width, f.height)
        fx, fy, cx, cy = cam.params
        # COLMAP's principal point is ours + 0.5 (its top-left pixel centre is at 0.5, 0.5)
        np.testing.assert_allclose(
            [fx, fy, cx - 0.5, cy - 0.5], [f.K[0, 0], f.K[1, 1], f.K[0, 2], f.K[1, 2]]
        )


def test_colmap_shares_cameras_and_reads_back_with_our_colmap_reader(tmp_path: Path) -> None:
    from reloc_cli.data.colmap_model import _cam_from_world, _camera_K

    frames = random_frames(tmp_path)
    frames = [
        ExportFrame(f.name, f.cam_from_world, frames[0].K, 640, 480, f.image_path) for f in frames
    ]
    write_poses("colmap", frames, tmp_path / "model")
    rec = pycolmap.Reconstruction(str(tmp_path / "model"))
    assert len(rec.cameras) == 1
    for im, f in zip(sorted(rec.images.values(), key=lambda i: i.image_id), frames, strict=True):
        np.testing.assert_allclose(_cam_from_world(im), f.cam_from_world, atol=1e-12)
        np.testing.assert_allclose(_camera_K(rec.cameras[im.camera_id], tmp_path), f.K)


def test_nerfstudio_round_trip_and_axes(tmp_path: Path) -> None:
    frames = random_frames(tmp_path)
    out = tmp_path / "ns" / "transforms.json"
    write_poses("nerfstudio", frames, out)
    meta = json.loads(out.read_text())
    assert meta["camera_model"] == "OPENCV" and "fl_x" not in meta  # K differ: per frame
    back = read_nerfstudio(out)
    for f, entry in zip(frames, meta["frames"], strict=True):
        assert (out.parent / entry["file_path"]).resolve() == f.image_path.resolve()
        cam_from_world, K = back[entry["file_path"]]
        np.testing.assert_allclose(cam_from_world, f.cam_from_world, atol=1e-12)
        np.testing.assert_allclose(K, f.K)
        assert entry["cx"] == pytest.approx(f.K[0, 2] + 0.5)
        # OpenGL camera: it looks along -z, y is up; ours (OpenCV) looks along +z, y down
        T = np.asarray(entry["transform_matrix"])
        world_from_cam = g.invert_rigid(f.cam_from_world)
        np.testing.assert_allclose(-T[:3, 2], world_from_cam[:3, 2], atol=1e-12)
        np.testing.assert_allclose(-T[:3, 1], world_from_cam[:3, 1], atol=1e-12)
        np.testing.assert_allclose(T[:3, 3], world_from_cam[:3, 3], atol=1e-12)
    shared = [
        ExportFrame(f.name, f.cam_from_world, frames[0].K, 640, 480, f.image_path) for f in frames
    ]
    write_poses("nerfstudio", shared, out, overwrite=True)
    meta = json.loads(out.read_text())
    assert meta["fl_x"] == 300.0 and meta["w"] == 640 and "fl_x" not in meta["frames"][0]


def test_7scenes_round_trip(tmp_path: Path) -> None:
    frames = random_frames(tmp_path)
    written = write_poses("7scenes", frames, tmp_path / "poses")
    assert (tmp_path / "poses" / "seq-00" / "frame-000000.pose.txt") in written
    back = read_7scenes_poses(tmp_path / "poses")
    assert sorted(back) == sorted(f.name for f in frames)
    for f in frames:
        np.testing.assert_allclose(back[f.name], f.cam_from_world, atol=1e-10)
    # the file is world_from_cam: its translation is the camera centre
    text = (tmp_path / "poses" / "seq-00" / "frame-000000.pose.txt").read_text().split()
    centre = np.array(text, float).reshape(4, 4)[:3, 3]
    np.testing.assert_allclose(centre, g.invert_rigid(frames[0].cam_from_world)[:3, 3], atol=1e-10)


def test_ace_round_trip_and_columns(tmp_path: Path) -> None:
    frames = random_frames(tmp_path)
    write_poses("ace", frames, tmp_path / "poses_scene.txt")
    back = read_ace_poses(tmp_path / "poses_scene.txt")
    for f in frames:
        np.testing.assert_allclose(back[f.name], f.cam_from_world, atol=1e-12)
    first = (tmp_path / "poses_scene.txt").read_text().splitlines()[0].split()
    assert len(first) == 11 and first[0] == frames[0].name
    q = np.array(first[1:5], float)
    np.testing.assert_allclose(
        q, g.matrix_to_quat_wxyz(frames[0].cam_from_world[:3, :3])
    )  # w first
    assert (float(first[8]), float(first[9]), int(first[10])) == (0.0, 0.0, 100)  # r, t, inliers


def test_export_frames_leaves_failures_out_and_scores_against_the_scene() -> None:
    from reloc_cli.data.frame import Frame

    rng = np.random.default_rng(1)
    T = g.rigid(g.quat_wxyz_to_matrix(rng.normal(size=4)), rng.normal(size=3))
    off = g.invert_rigid(g.rigid(np.eye(3), [0.03, 0.0, 0.04]) @ g.invert_rigid(T))  # 5 cm off
    truth = Frame("a", Path("/x/a.png"), g.invert_rigid(T), np.eye(3), 4, 4, "test", "s", 0)
    records = [PoseRecord("a", off, 12, 1.0), PoseRecord("b", None, 0, 1.0, "failed:x")]
    frames, failed = export_frames(records, {"a": truth})
    assert failed == 1 and [f.name for f in frames] == ["a"]
    assert frames[0].t_err_m == pytest.approx(0.05) and frames[0].r_err_deg == pytest.approx(0.0)
    alone, _ = export_frames(records)
    assert math.isnan(alone[0].t_err_m) and alone[0].K is None


def test_write_poses_refusals(tmp_path: Path) -> None:
    frames = random_frames(tmp_path, 2)
    write_poses("ace", frames, tmp_path / "p.txt")
    with pytest.raises(ConfigError, match="--overwrite"):
        write_poses("ace", frames, tmp_path / "p.txt")
    bare = [ExportFrame("a", frames[0].cam_from_world)]
    with pytest.raises(ConfigError, match="needs intrinsics"):
        write_poses("colmap", bare, tmp_path / "m")
    with pytest.raises(ConfigError, match="unknown pose format"):
        write_poses("bundler", frames, tmp_path / "b")
    with pytest.raises(ConfigError, match="cannot be used as a file path"):
        write_poses("7scenes", [ExportFrame("../up", frames[0].cam_from_world)], tmp_path / "s")
    with pytest.raises(ConfigError, match="no localized frames"):
        write_poses("ace", [], tmp_path / "q.txt")


def test_ply_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    xyz = rng.normal(size=(50, 3))
    rgb = rng.integers(0, 256, size=(50, 3)).astype(np.uint8)
    write_ply(tmp_path / "p.ply", xyz, rgb, comment="test")
    data = (tmp_path / "p.ply").read_bytes()
    assert data.startswith(
        b"ply\nformat binary_little_endian 1.0\ncomment test\nelement vertex 50\n"
    )
    back_xyz, back_rgb = read_ply(tmp_path / "p.ply")
    np.testing.assert_allclose(back_xyz, xyz, rtol=1e-6, atol=1e-6)  # float32 on disk
    np.testing.assert_array_equal(back_rgb, rgb)


def test_select_frames() -> None:
    names = ["a", "b", "c", "d", "e"]
    assert select_frames(names, every=2) == [0, 2, 4]
    assert select_frames(names, ["d", "b"]) == [1, 3]
    with pytest.raises(ConfigError, match="'z' is not in the split"):
        select_frames(names, ["z"])


@pytest.fixture
def world(tmp_path: Path) -> World:
    return build_world(tmp_path)


def test_predicted_points_keep_exactly_the_final_poses_inliers(world: World) -> None:
    from helpers.stand_in_model import exact_coordinates

    predicted = predict_scene_points(
        world.run, world.scene, solver_options=OPTIONS, device="cpu", model_loader=world.load_model
    )
    assert [p.name for p in predicted] == world.test_names
    records = {r.name: r for r in read_pose_file(world.poses)}
    for i, (p, img) in enumerate(zip(predicted, world.test_images, strict=True)):
        rec = records[p.name]
        if i == FAILING:
            assert p.cam_from_world is None and not p.inlier_N.any() and rec.status != "ok"
            continue
        # the same pose and inlier count as `localize` wrote
        np.testing.assert_allclose(p.cam_from_world, rec.cam_from_world, atol=1e-9)
        assert int(p.inlier_N.sum()) == rec.inliers
        rgb = cv2.cvtColor(cv2.imread(str(img.path)), cv2.COLOR_BGR2RGB)
        net_in = network_input(rgb)
        h, w = net_in.shape[0] // 8, net_in.shape[1] // 8
        clean = exact_coordinates(
            img, net_in.shape[1], net_in.shape[0], np.random.default_rng(0), 0.0
        )
        clean = clean.reshape(3, -1).T
        corrupted = ~np.isclose(p.xyz_N3, clean, atol=1e-6).all(axis=1) & np.isfinite(clean).all(
            axis=1
        )
        corrupted &= np.isfinite(p.xyz_N3).all(axis=1)
        assert corrupted.sum() > 0.2 * len(clean)  # the stand-in's 30 % outliers
        # the inliers: predictions the final pose projects within the threshold of their cell
        sx, sy = net_in.shape[1] / img.width, net_in.shape[0] / img.height
        K_net = g.scale_intrinsics(img.K, sx, sy)
        cells = np.stack(np.meshgrid(np.arange(w), np.arange(h), indexing="xy"), -1).reshape(-1, 2)
        uv, z = g.project(K_net, p.cam_from_world, np.nan_to_num(p.xyz_N3, nan=1e9))
        err = np.linalg.norm(uv - (8 * cells + 3.5), axis=1)
        expected = (z > 0) & (err < OPTIONS.threshold_px) & np.isfinite(p.xyz_N3).all(axis=1)
        np.testing.assert_array_equal(p.inlier_N, expected)
        assert (p.inlier_N & corrupted).sum() <= 0.03 * corrupted.sum()  # outliers dropped
        good = np.isfinite(p.xyz_N3).all(axis=1) & ~corrupted
        assert p.inlier_N[good].mean() > 0.95  # and the exact points kept
        # colours: the mean of each cell's 8x8 block of the network input
        r, c = 3, 5
        block = net_in[8 * r : 8 * r + 8, 8 * c : 8 * c + 8].reshape(-1, 3).mean(axis=0)
        np.testing.assert_allclose(p.rgb_N3[r * w + c], block, atol=1.0)
        assert p.rgb_N3.shape == (h * w, 3)


def invoke(*args, loaders: Loaders | None = None):
    return CliRunner().invoke(app, ["export", *map(str, args)], obj=loaders)


def test_cli_exports_poses_and_ply(world: World, tmp_path: Path) -> None:
    out = tmp_path / "colmap"
    result = invoke(world.poses, "--poses", "colmap", out)  # scene from the side file
    assert result.exit_code == 0, result.output
    assert f"wrote {len(world.test_images) - 1} poses as colmap" in result.stderr
    assert "(1 failed frames left out)" in result.stderr
    rec = pycolmap.Reconstruction(str(out))
    records = {r.name: r for r in read_pose_file(world.poses)}
    for im in rec.images.values():
        rigid = im.cam_from_world() if callable(im.cam_from_world) else im.cam_from_world
        np.testing.assert_allclose(rigid.matrix(), records[im.name].cam_from_world[:3], atol=1e-9)
    result = invoke(world.poses, "--poses", "ace", tmp_path / "ace.txt", "--scene", world.scene)
    assert result.exit_code == 0, result.output
    lines = (tmp_path / "ace.txt").read_text().splitlines()
    t_errs = [float(line.split()[9]) for line in lines]
    assert len(lines) == len(world.test_images) - 1 and max(t_errs) < 0.01  # exact stand-in
    result = invoke(
        world.poses, "--model", world.run, "--ply", tmp_path / "p.ply", "--every", 1, "-q",
        loaders=world.loaders,
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    xyz, _ = read_ply(tmp_path / "p.ply")
    total = sum(r.inliers for r in records.values() if r.ok)
    assert len(xyz) == total and f"wrote {total:,} points" in result.stderr
    assert "1 frames not localized" in result.stderr
    result = invoke(
        "--model", world.run, "--scene", world.scene, "--ply", tmp_path / "p.ply",
        loaders=world.loaders,
    )  # fmt: skip
    assert result.exit_code == 1 and "--overwrite" in result.stderr


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        ([], "nothing to export"),
        (["--poses", "colmap", "x"], "needs a pose file"),
        (["--ply", "p.ply"], "--ply needs --model and --scene"),
    ],
)
def test_cli_bad_input_is_one_line(args, needle, tmp_path: Path) -> None:
    result = invoke(*args)
    assert result.exit_code == 1, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], result.stderr


def test_cli_unknown_format_is_one_line(world: World, tmp_path: Path) -> None:
    result = invoke(world.poses, "--poses", "bundler", tmp_path / "x")
    assert result.exit_code == 1 and "unknown pose format 'bundler'" in result.stderr
