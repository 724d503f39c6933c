"""Bad input to `reloc localize` (issues 13, 35): an --out that is one of its own inputs,
bad photos among good ones, a --camera that does not fit, a negative --seed, and
--method sift from another working folder. The checks every case makes are in
helpers/bad_input.py."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from helpers.bad_input import BAD_INPUT_BOX, digest, invoke, one_line, truncate
from helpers.box_scene import BoxScene
from reloc_cli.cli.common import Loaders
from reloc_cli.data.map_dataset import MAP_FILE, MAP_FORMAT
from reloc_cli.localization.pose_file import read_pose_file
from reloc_cli.mapping.camera import MapCamera, PinholeCamera

BOX_OPTIONS = BAD_INPUT_BOX  # the box fixture's room: the one `trained` was trained on


LOCALIZE_OUT_CASES = ["the scene file", "the checkpoint", "a query image", "the side file"]


@pytest.mark.parametrize("case", LOCALIZE_OUT_CASES)
def test_localize_never_writes_over_an_input(
    case: str, box: BoxScene, trained: Path, tmp_path: Path
) -> None:
    image = next(Path(f.image_path) for f in box.scene.frames if f.split == "test")
    scene = box.path
    if case == "the side file":  # --out X writes X and X.json: here X.json is the scene
        scene = Path(shutil.copyfile(box.path, tmp_path / "scene.json"))
    out = {
        "the scene file": box.path,
        "the checkpoint": trained / "checkpoint.pt",
        "a query image": image,
        "the side file": tmp_path / "scene",
    }[case]
    if case == "a query image":
        args = ["localize", image, "--focal", "60", "--model", trained, "--out", out]
    else:
        args = ["localize", "--scene", scene, "--model", trained, "--out", out]
    before = {p: digest(p) for p in (box.path, trained, image, tmp_path)}
    one_line(invoke(*args, "--overwrite", "-q"), "this command reads")
    assert {p: digest(p) for p in (box.path, trained, image, tmp_path)} == before


def _box_K(box: BoxScene) -> str:
    K = box.scene.frames[0].K
    return f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}"


def test_a_bad_image_among_good_loose_images(box: BoxScene, trained: Path, tmp_path: Path) -> None:
    """Four good photos, one that is not an image, one truncated (issue 35, item 3): the
    good ones are localized, the bad ones written as failed:unreadable-image and named
    in the summary; the pose file and its side file hold all six."""
    folder = tmp_path / "q"
    folder.mkdir()
    good = [Path(f.image_path) for f in box.scene.frames][:4]
    for i, image in enumerate(good):
        shutil.copyfile(image, folder / f"good{i}.png")
    (folder / "bad.png").write_text("not an image\n")
    shutil.copyfile(good[0], folder / "trunc.png")
    truncate(folder / "trunc.png")
    out = tmp_path / "p.txt"
    result = invoke("localize", folder, "--K", _box_K(box), "--model", trained, "--out", out)
    assert result.exit_code == 0, result.output
    assert "Traceback" not in result.output
    status = {r.name: r.status for r in read_pose_file(out)}
    assert len(status) == 6
    assert status["bad.png"] == status["trunc.png"] == "failed:unreadable-image"
    assert all(status[f"good{i}.png"] != "failed:unreadable-image" for i in range(4))
    assert "cannot read bad.png: cannot decode image" in result.stdout
    assert "cannot read trunc.png" in result.stdout and "truncated PNG" in result.stdout
    side = json.loads(out.with_name("p.txt.json").read_text())
    assert side["counts"]["images"] == 6
    reasons = {f["name"]: f["reason"] for f in side["frames"]}
    assert reasons["trunc.png"] == "unreadable-image"


@pytest.mark.parametrize("damage", ["not an image", "truncated"])
def test_no_loose_image_readable_is_one_line(
    damage: str, box: BoxScene, trained: Path, tmp_path: Path
) -> None:
    """Nothing to localize at all is an error, not a pose file of failures."""
    bad = tmp_path / "bad.png"
    shutil.copyfile(box.scene.frames[0].image_path, bad)
    if damage == "truncated":
        truncate(bad)
    else:
        bad.write_text("hello\n")
    out = tmp_path / "p.txt"
    result = invoke("localize", bad, "--K", _box_K(box), "--model", trained, "--out", out)
    one_line(result, bad, "PNG" if damage == "truncated" else "cannot decode")
    assert not out.exists()


def _map_dataset(folder: Path, width: int, height: int) -> Path:
    """A `reloc map` dataset's map.json with one pinhole camera of this size."""
    folder.mkdir()
    params = (50.0, 50.0, width / 2, height / 2)
    camera = MapCamera(1, "PINHOLE", width, height, params, PinholeCamera(width, height, params))
    meta = {"format": MAP_FORMAT, "cameras": [camera.to_dict()]}
    (folder / MAP_FILE).write_text(json.dumps(meta))
    return folder


CAMERA_CASES = {
    "a missing folder": (lambda tmp: tmp / "nowhere", "no map.json"),
    "a folder that is not a map": (lambda tmp: tmp, "no map.json"),
    "a map of another image size": (
        lambda tmp: _map_dataset(tmp / "map", 320, 240),
        "image is 64x48 but the map's camera is 320x240",
    ),
}


@pytest.mark.parametrize("case", list(CAMERA_CASES))
def test_localize_camera_that_does_not_fit(
    case: str, box: BoxScene, trained: Path, tmp_path: Path
) -> None:
    """`localize --camera MAP` with a missing map, or one of another camera: one line
    naming it, before the model is loaded."""
    make, needle = CAMERA_CASES[case]
    camera = make(tmp_path)
    image = Path(next(f.image_path for f in box.scene.frames if f.split == "test"))
    out = tmp_path / "p.txt"
    loaders = Loaders(model=lambda path, device: pytest.fail("the model was loaded"))
    result = invoke(
        "localize", image, "--camera", camera, "--model", trained, "--out", out, loaders=loaders
    )
    one_line(result, needle)
    assert not out.exists()


def test_localize_seed_must_not_be_negative(box: BoxScene, trained: Path, tmp_path: Path) -> None:
    """A numpy ValueError before options were checked fields (issue 35, item 8)."""
    out = tmp_path / "p.txt"
    args = ["localize", "--scene", box.path, "--model", trained, "--out", out, "--seed", "-1"]
    one_line(invoke(*args, "-q"), "--seed must be >= 0, got -1")
    assert not out.exists()


@pytest.fixture(scope="module")
def sift_scene(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A synthetic room prepared with COLMAP (its work folder holds the SIFT map), from
    a working folder that the test then leaves."""
    root = tmp_path_factory.mktemp("sift")
    data = root / "room"
    assert invoke("synth", data, "--frames", "8", "--train-sequences", "2",
                  "--test-sequences", "1", "--width", "160", "--height", "120",
                  "-q").exit_code == 0  # fmt: skip
    cwd = Path.cwd()
    os.chdir(root)
    try:
        result = invoke("prepare", "room", "--out", "room.h5", "--no-dense", "-q")
    finally:
        os.chdir(cwd)
    assert result.exit_code == 0, result.output
    return root / "room.h5"


@pytest.mark.parametrize("where", ["another working folder", "scene and work folder moved"])
def test_sift_from_another_working_folder(
    where: str, sift_scene: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The scene file records prepare's COLMAP work folder relative to itself, not to
    the folder prepare ran in (issue 35, item 7)."""
    scene = sift_scene
    if where == "scene and work folder moved":
        moved = tmp_path / "moved"
        moved.mkdir()
        scene = Path(shutil.copy(sift_scene, moved))
        shutil.copytree(sift_scene.with_suffix(".colmap"), moved / "room.colmap")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    result = invoke("localize", "--scene", scene, "--method", "sift", "--out", "s.txt", "-q")
    assert result.exit_code == 0, result.output
    side = json.loads((elsewhere / "s.txt.json").read_text())
    assert side["sift_map"]["workdir"] == str(scene.with_suffix(".colmap").resolve())
