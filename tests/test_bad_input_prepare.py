"""Bad input to `reloc prepare` (issue 13): files it does not own as --out, a --workdir
it would damage, images it cannot decode and image names it cannot store. Each case is
one row; the checks every case makes are in helpers/bad_input.py."""

from __future__ import annotations

from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest

from helpers.bad_input import digest, invoke, one_line, truncate
from helpers.datasets import make_7scenes, make_dsac
from reloc_cli.scene.io import load_scene


def _foreign_h5(path: Path) -> None:
    with h5py.File(path, "w") as h5:
        h5["x"] = np.arange(3)


PREPARE_OUT_CASES = {
    # name: (make the existing --out, where, refused without --overwrite, with it)
    "an unrelated text file": (lambda p: p.write_text("my notes\n"), "notes.txt", True, False),
    "an unrelated HDF5 file": (_foreign_h5, "other.h5", True, False),
    "a file of the dataset": (None, "data/train/poses/00000.txt", True, True),
    "a calibration file of the dataset": (None, "data/test/calibration/00000.txt", True, True),
    "TrainSplit.txt of a 7-Scenes dataset": (None, "seven/TrainSplit.txt", True, True),
}


@pytest.mark.parametrize("overwrite", [False, True], ids=["plain", "--overwrite"])
@pytest.mark.parametrize("case", list(PREPARE_OUT_CASES))
def test_prepare_never_replaces_a_file_it_does_not_own(
    case: str, overwrite: bool, dataset: Path, tmp_path: Path
) -> None:
    make, where, refused, refused_overwrite = PREPARE_OUT_CASES[case]
    if where.startswith("seven/"):
        make_7scenes(tmp_path / "seven")
        dataset = tmp_path / "seven"
    out = tmp_path / where
    if make is not None:
        make(out)
    before = digest(out) | digest(dataset)
    mode = out.stat().st_mode
    args = ["prepare", dataset, "--out", out, "--covis", "none", "-q"]
    result = invoke(*args, *(["--overwrite"] if overwrite else []))
    if refused_overwrite or (refused and not overwrite):
        one_line(result, out, "--overwrite" if not refused_overwrite else "not part of it")
        assert digest(out) | digest(dataset) == before and out.stat().st_mode == mode
    else:
        assert result.exit_code == 0, result.output
        assert len(load_scene(out).frames) == 5


def test_prepare_replaces_its_own_scene_file(dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "scene.h5"
    for _ in range(2):
        result = invoke("prepare", dataset, "--out", out, "--covis", "none", "-q")
        assert result.exit_code == 0, result.output
    assert len(load_scene(out).frames) == 5


def _foreign_colmap_folder(data: Path, tmp: Path) -> Path:
    (tmp / "w").mkdir()
    (tmp / "w" / "database.db").write_text("someone else's\n")
    return tmp / "w"


WORKDIR_CASES = {
    "the dataset folder": (lambda data, tmp: data, "holds the dataset"),
    "a folder above the dataset": (lambda data, tmp: tmp, "holds the dataset"),
    "a foreign COLMAP folder": (_foreign_colmap_folder, "not a work folder of `reloc prepare`"),
}  # (a file as --workdir is a usage error of the option's type, exit code 2)


@pytest.mark.parametrize("case", list(WORKDIR_CASES))
def test_prepare_refuses_a_workdir_it_would_damage(
    case: str, dataset: Path, tmp_path: Path
) -> None:
    make, needle = WORKDIR_CASES[case]
    workdir = make(dataset, tmp_path)
    before = digest(tmp_path)
    result = invoke(
        "prepare", dataset, "--out", tmp_path / "out" / "s.h5", "--workdir", workdir, "-q"
    )
    one_line(result, "--workdir", needle)
    assert digest(tmp_path) == before


def _to_truncated_jpeg(png: Path) -> Path:
    jpg = png.with_suffix(".jpg")
    cv2.imwrite(str(jpg), cv2.imread(str(png)))
    png.unlink()
    truncate(jpg)
    return jpg


IMAGE_CASES = {
    "truncated PNG": (lambda root: truncate(root / "train/rgb/00001.png") or "00001.png",
                      "truncated PNG"),
    "truncated JPEG": (lambda root: _to_truncated_jpeg(root / "train/rgb/00001.png").name,
                       "truncated JPEG"),
    "truncated test image": (lambda root: truncate(root / "test/rgb/00000.png") or "00000.png",
                             "truncated PNG"),
    "not an image": (lambda root: (root / "train/rgb/00002.png").write_bytes(b"hello") and "00002.png",
                     "cannot decode image"),
}  # fmt: skip


@pytest.mark.parametrize("covis", ["none", "colmap"])
@pytest.mark.parametrize("case", list(IMAGE_CASES))
def test_prepare_decodes_every_image(
    case: str, covis: str, dataset: Path, tmp_path: Path, capfd: pytest.CaptureFixture
) -> None:
    damage, needle = IMAGE_CASES[case]
    name = damage(dataset)
    out = tmp_path / "s.h5"
    one_line(invoke("prepare", dataset, "--out", out, "--covis", covis, "-q"), name, needle)
    assert not out.exists() and not (tmp_path / "s.colmap" / "database.db").exists()
    assert "Premature end" not in capfd.readouterr().err  # the file was never half-decoded


NAME_CASES = {
    "a space": ("my frame ", "has a space"),
    "a non-ASCII letter": ("café-", "non-ASCII letter 'é'"),
    "a tab": ("a\tb-", "whitespace character"),
}


@pytest.mark.parametrize("case", list(NAME_CASES))
def test_prepare_rejects_image_names_before_any_work(case: str, tmp_path: Path) -> None:
    prefix, needle = NAME_CASES[case]
    make_dsac(tmp_path / "data", counts=(3, 2), prefix=prefix)
    out = tmp_path / "s.h5"
    one_line(invoke("prepare", tmp_path / "data", "--out", out, "-q"), needle, "rename the file")
    assert not out.exists() and not (tmp_path / "s.colmap").exists()


@pytest.mark.parametrize("kinds", [("color.png", "pose.txt", "depth.png"), ("pose.txt",),
                                   ("color.png",)], ids=["all files", "pose", "image"])  # fmt: skip
def test_a_7scenes_frame_name_with_a_space(kinds: tuple[str, ...], tmp_path: Path) -> None:
    """`frame 000001.color.png` was left out with no word (15 frames instead of 16;
    issue 35, item 5): now one line naming the file, before any work."""
    make_7scenes(tmp_path / "seven")
    for kind in kinds:
        old = tmp_path / "seven" / "seq-01" / f"frame-000001.{kind}"
        old.rename(old.with_name(f"frame 000001.{kind}"))
    out = tmp_path / "s.h5"
    name = f"frame 000001.{kinds[0]}"
    args = ["prepare", tmp_path / "seven", "--out", out, "--covis", "none", "-q"]
    one_line(invoke(*args), name, "has a space", "rename the file")
    assert not out.exists()


BAD_OPTION_CASES = {
    # issue 35, items 6 and 9: accepted silently, or a COLMAP check and a traceback,
    # before every option was a checked field
    "--target-height 0": (["--target-height", "0"], "--target-height must be at least 16"),
    "--target-height -5": (["--target-height", "-5"], "--target-height must be at least 16"),
    "--sift-peak-threshold -1": (["--sift-peak-threshold", "-1"],
                                 "--sift-peak-threshold must be positive"),
}  # fmt: skip


@pytest.mark.parametrize("case", list(BAD_OPTION_CASES))
def test_prepare_bad_option_values(case: str, dataset: Path, tmp_path: Path) -> None:
    extra, needle = BAD_OPTION_CASES[case]
    out = tmp_path / "s.h5"
    one_line(invoke("prepare", dataset, "--out", out, *extra, "-q"), needle)
    assert not out.exists() and not (tmp_path / "s.colmap").exists()
