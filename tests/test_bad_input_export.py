"""Bad input to `reloc export` (issue 35): an output that is one of its own inputs
(`--overwrite` or not), a file of the scene's dataset, and `--ply` over an existing
file. The checks every case makes are in helpers/bad_input.py."""

from __future__ import annotations

import stat
from pathlib import Path

import pytest

from helpers.bad_input import BAD_INPUT_BOX, digest, gt_poses, invoke, one_line
from helpers.box_scene import BoxScene, build_box_scene
from reloc_cli.export.ply import read_ply

BOX_OPTIONS = BAD_INPUT_BOX  # the box fixture's room: the one `trained` was trained on


def _poses(box: BoxScene, tmp_path: Path) -> Path:
    """The box's test poses as a pose file, with a side file."""
    poses = gt_poses(box, tmp_path / "p.txt")
    (tmp_path / "p.txt.json").write_text("{}\n")
    return poses


POSES_OUT_CASES = {
    # name: (format, the output given the pose file and the box scene)
    "ace over the pose file": ("ace", lambda p, box: p),
    "nerfstudio over the pose file": ("nerfstudio", lambda p, box: p),
    "ace over the side file": ("ace", lambda p, box: p.with_name(p.name + ".json")),
    "ace over the scene file": ("ace", lambda p, box: box.path),
    "ace over an image of the scene's dataset": (
        "ace", lambda p, box: next(Path(f.image_path) for f in box.scene.frames),
    ),
}  # fmt: skip


@pytest.mark.parametrize("overwrite", [False, True], ids=["plain", "--overwrite"])
@pytest.mark.parametrize("case", list(POSES_OUT_CASES))
def test_export_never_writes_over_an_input(
    case: str, overwrite: bool, box: BoxScene, tmp_path: Path
) -> None:
    """An output is never an input of the same command, --overwrite or not (item 2)."""
    fmt, target = POSES_OUT_CASES[case]
    poses = _poses(box, tmp_path)
    out = target(poses, box)
    args = ["export", poses, "--poses", fmt, out, "--scene", box.path]
    before = {p: digest(p) for p in (box.path.parent, tmp_path)}
    result = invoke(*args, *(["--overwrite"] if overwrite else []))
    one_line(result, f"--poses {fmt}", out, "choose")
    assert {p: digest(p) for p in (box.path.parent, tmp_path)} == before


def test_export_7scenes_never_writes_over_the_dataset(tmp_path: Path) -> None:
    """--poses 7scenes into the folder the scene was prepared from: its own pose files
    (here seq-test/000.pose.txt, standing for a 7-Scenes ground-truth file) are kept."""
    box = build_box_scene(tmp_path / "box", train_per_sequence=2, train_sequences=1)
    poses = _poses(box, tmp_path)
    name = next(f.name for f in box.scene.frames if f.split == "test")
    existing = box.scene.root / f"{name}.pose.txt"
    existing.parent.mkdir()
    existing.write_text("the dataset's ground truth\n")
    args = ["export", poses, "--poses", "7scenes", box.scene.root, "--scene", box.path]
    one_line(invoke(*args, "--overwrite"), existing, "dataset")
    assert existing.read_text() == "the dataset's ground truth\n"


def _ply_args(box: BoxScene, run: Path, out: Path) -> list:
    return ["export", "--ply", out, "--model", run, "--scene", box.path, "--every", "1", "-q"]


def test_export_ply_over_an_existing_file(box: BoxScene, trained: Path, tmp_path: Path) -> None:
    """--ply over an existing file: refused without --overwrite (the file unchanged);
    with it, replaced atomically, keeping the file's mode."""
    out = tmp_path / "points.ply"
    out.write_text("my own points\n")
    out.chmod(0o640)
    one_line(invoke(*_ply_args(box, trained, out)), out, "--overwrite")
    assert out.read_text() == "my own points\n"
    result = invoke(*_ply_args(box, trained, out), "--overwrite")
    assert result.exit_code == 0, result.output
    xyz, rgb = read_ply(out)
    assert len(xyz) == len(rgb)
    assert stat.S_IMODE(out.stat().st_mode) == 0o640
    assert not list(tmp_path.glob(".points.ply.*.tmp"))


PLY_OUT_CASES = {
    "the checkpoint of --model": lambda box, run, poses: run / "checkpoint.pt",
    "the scene file": lambda box, run, poses: box.path,
    "the pose file": lambda box, run, poses: poses,
}


@pytest.mark.parametrize("case", list(PLY_OUT_CASES))
def test_export_ply_never_writes_over_an_input(
    case: str, box: BoxScene, trained: Path, tmp_path: Path
) -> None:
    poses = _poses(box, tmp_path)
    out = PLY_OUT_CASES[case](box, trained, poses)
    args = [*_ply_args(box, trained, out)[:1], poses, *_ply_args(box, trained, out)[1:]]
    before = {p: digest(p) for p in (box.path, trained, tmp_path)}
    one_line(invoke(*args, "--overwrite"), "--ply", out, "this command reads")
    assert {p: digest(p) for p in (box.path, trained, tmp_path)} == before


def test_export_ply_and_poses_are_two_files(box: BoxScene, trained: Path, tmp_path: Path) -> None:
    """Both outputs are checked before the first is written."""
    poses = _poses(box, tmp_path)
    out = tmp_path / "out.txt"
    args = ["export", poses, "--poses", "ace", out, *_ply_args(box, trained, out)[1:]]
    one_line(invoke(*args), "--ply and --poses both name")
    assert not out.exists()
