"""Bad input: each case gives one InputError line naming the file (and line), never a traceback."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from helpers.datasets import make_7scenes, make_cambridge, make_colmap_text, make_dsac
from reloc_cli.cli.common import handle_errors
from reloc_cli.data.frame import Frame
from reloc_cli.data.images import load_depth_m, load_rgb
from reloc_cli.data.options import ReaderOptions
from reloc_cli.data.read import detect_format, read_dataset
from reloc_cli.errors import ConfigError, InputError


def _error(fn, *args, **kwargs) -> InputError:
    with pytest.raises(InputError) as exc:
        fn(*args, **kwargs)
    message = str(exc.value)
    assert "\n" not in message and exc.value.path is not None
    assert message.startswith(str(exc.value.path))
    return exc.value


def _read_error(root: Path, **options) -> InputError:
    return _error(read_dataset, root, options=ReaderOptions(**options))


# --- 7-Scenes -----------------------------------------------------------------------------


@pytest.fixture
def seven(tmp_path):
    make_7scenes(tmp_path)
    return tmp_path


def test_7scenes_missing_image(seven):
    (seven / "seq-01" / "frame-000001.color.png").unlink()
    err = _read_error(seven)
    assert "colour image missing" in err.message and "frame-000001" in str(err.path)


def test_7scenes_undecodable_image(seven):
    (seven / "seq-01" / "frame-000000.color.png").write_bytes(b"not a png at all")
    err = _read_error(seven)
    assert "cannot decode" in err.message and err.path.name == "frame-000000.color.png"


def test_truncated_image_fails_in_load_rgb(seven):
    path = seven / "seq-01" / "frame-000000.color.png"
    path.write_bytes(path.read_bytes()[:60])  # header intact, pixels gone
    frames = read_dataset(seven)
    frame = next(f for f in frames if f.image_path == path.resolve())
    err = _error(load_rgb, frame.image_path)
    assert "cannot decode" in err.message


@pytest.mark.parametrize("name", ["frame 000001.color.png", "frame_000001.pose.txt",
                                  "frame-0001a.depth.png"])  # fmt: skip
def test_7scenes_frame_name_that_would_be_dropped(seven, name):
    """A frame file not named frame-<number>.<kind> was left out silently (issue 35)."""
    kind = name.split(".", 1)[1]
    (seven / "seq-01" / f"frame-000001.{kind}").rename(seven / "seq-01" / name)
    err = _read_error(seven)
    assert err.path.name == name and "rename the file" in err.message


def test_7scenes_pose_file_missing(seven):
    (seven / "seq-02" / "frame-000000.pose.txt").unlink()
    err = _read_error(seven)
    assert "pose file missing" in err.message and err.path.name == "frame-000000.pose.txt"


@pytest.mark.parametrize(
    ("text", "line", "message"),
    [
        ("1 0 0 0\n0 1 0 0\n0 0 1 x\n0 0 0 1\n", 3, "not a number"),
        ("1 0 0 0\n0 1 0 nan\n0 0 1 0\n0 0 0 1\n", 2, "NaN or inf"),
        ("1 0 0 0\n0 1 0 inf\n0 0 1 0\n0 0 0 1\n", 2, "NaN or inf"),
        ("1.1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", None, "not a rotation"),
        ("1 0 0 0\n0 1 0 0\n0 0 -1 0\n0 0 0 1\n", None, "not a rotation"),  # a reflection
        ("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 1 1\n", None, "last row"),
        ("1 0 0 0\n0 1 0 0\n0 0 1 0\n", None, "expected 4 lines"),
        ("1 0 0 0\n0 1 0 0\n0 0 1\n0 0 0 1\n", 3, "expected 4 numbers"),
    ],
)
def test_7scenes_bad_pose_file(seven, text, line, message):
    pose = seven / "seq-01" / "frame-000001.pose.txt"
    pose.write_text(text)
    err = _read_error(seven)
    assert err.path == pose and err.line == line and message in err.message


def test_7scenes_split_names_missing_sequence(seven):
    (seven / "TestSplit.txt").write_text("sequence2\nsequence9\n")
    err = _read_error(seven)
    assert err.path.name == "TestSplit.txt" and err.line == 2 and "seq-09" in err.message


def test_7scenes_split_line_unparsable(seven):
    (seven / "TrainSplit.txt").write_text("# comment\nsequence1\nstairs\n")
    err = _read_error(seven)
    assert err.path.name == "TrainSplit.txt" and err.line == 3


def test_7scenes_empty_split(seven):
    (seven / "TestSplit.txt").write_text("\n")
    err = _read_error(seven)
    assert "no test frames" in err.message


def test_7scenes_sequence_in_both_splits(seven):
    (seven / "TestSplit.txt").write_text("sequence1\n")
    assert "both train and test" in _read_error(seven).message


def test_7scenes_missing_split_file(seven):
    (seven / "TrainSplit.txt").unlink()
    err = _read_error(seven)
    assert err.path.name == "TrainSplit.txt" and "not found" in err.message


def test_7scenes_bad_intrinsics_file(seven):
    (seven / "intrinsics.txt").write_text("525 0 320\n0 525 240\n")
    err = _read_error(seven)
    assert err.path.name == "intrinsics.txt" and "expected 3 lines" in err.message


# --- DSAC* / ACE --------------------------------------------------------------------------


def test_dsac_mismatched_counts(tmp_path):
    make_dsac(tmp_path, counts=(5, 2))
    (tmp_path / "train" / "poses" / "00004.txt").unlink()
    err = _read_error(tmp_path)
    assert "5 images in rgb/ but 4 poses" in err.message and "00004.png" in err.message
    assert err.path == tmp_path / "train" / "poses"


def test_dsac_extra_calibration(tmp_path):
    make_dsac(tmp_path)
    (tmp_path / "test" / "calibration" / "00077.txt").write_text("500\n")
    err = _read_error(tmp_path)
    assert "00077.txt has no image" in err.message


def test_dsac_depth_missing_for_one_frame(tmp_path):
    make_dsac(tmp_path)
    (tmp_path / "test" / "depth" / "00001.png").unlink()
    assert "no depth for image 00001.png" in _read_error(tmp_path).message


@pytest.mark.parametrize(
    ("text", "message"),
    [("500 0 270\n", "found 3 numbers"), ("-5\n", "not positive"), ("fx\n", "not a number")],
)
def test_dsac_bad_calibration(tmp_path, text, message):
    make_dsac(tmp_path)
    calib = tmp_path / "train" / "calibration" / "00001.txt"
    calib.write_text(text)
    err = _read_error(tmp_path)
    assert err.path == calib and message in err.message


def test_dsac_calibration_not_a_K(tmp_path):
    make_dsac(tmp_path)
    calib = tmp_path / "train" / "calibration" / "00001.txt"
    calib.write_text("500 0 270\n0 500 180\n0 0 2\n")
    assert _read_error(tmp_path).path == calib


def test_dsac_missing_test_split(tmp_path):
    make_dsac(tmp_path)
    for path in sorted((tmp_path / "test").rglob("*"), reverse=True):
        path.rmdir() if path.is_dir() else path.unlink()
    err = _read_error(tmp_path)
    assert "test/rgb/ not found" in err.message


def test_dsac_empty_test_split(tmp_path):
    make_dsac(tmp_path, counts=(3, 0))
    for folder in ("rgb", "poses", "calibration", "depth"):
        (tmp_path / "test" / folder).mkdir(parents=True, exist_ok=True)
    assert "no test frames" in _read_error(tmp_path).message


def test_dsac_missing_calibration_folder(tmp_path):
    make_dsac(tmp_path)
    for path in (tmp_path / "train" / "calibration").iterdir():
        path.unlink()
    (tmp_path / "train" / "calibration").rmdir()
    assert "calibration/ folder not found" in _read_error(tmp_path).message


# --- Cambridge ----------------------------------------------------------------------------


def test_cambridge_bad_line(tmp_path):
    make_cambridge(tmp_path)
    path = tmp_path / "dataset_test.txt"
    lines = path.read_text().splitlines()
    lines[4] = " ".join(lines[4].split()[:7])
    path.write_text("\n".join(lines) + "\n")
    err = _read_error(tmp_path)
    assert err.path == path and err.line == 5 and "7 fields" in err.message


def test_cambridge_nan_quaternion(tmp_path):
    make_cambridge(tmp_path)
    path = tmp_path / "dataset_train.txt"
    lines = path.read_text().splitlines()
    lines[3] = " ".join([*lines[3].split()[:4], "nan", *lines[3].split()[5:]])
    path.write_text("\n".join(lines) + "\n")
    err = _read_error(tmp_path)
    assert (err.path, err.line) == (path, 4) and "NaN" in err.message


def test_cambridge_missing_image(tmp_path):
    poses, _ = make_cambridge(tmp_path)
    name = sorted(poses)[0]
    (tmp_path / f"{name}.png").unlink()
    err = _read_error(tmp_path)
    assert name in err.message and err.line is not None


def test_cambridge_image_not_in_nvm(tmp_path):
    make_cambridge(tmp_path)
    nvm = tmp_path / "reconstruction.nvm"
    lines = nvm.read_text().splitlines()
    del lines[3]
    lines[2] = str(int(lines[2]) - 1)
    nvm.write_text("\n".join(lines))
    err = _read_error(tmp_path)
    assert "has no camera in reconstruction.nvm" in err.message
    assert err.path.name == "dataset_train.txt" and err.line == 4


def test_cambridge_missing_nvm(tmp_path):
    make_cambridge(tmp_path)
    (tmp_path / "reconstruction.nvm").unlink()
    assert _read_error(tmp_path).path.name == "reconstruction.nvm"


# --- COLMAP -------------------------------------------------------------------------------


def test_colmap_split_file_names_unknown_image(tmp_path):
    make_colmap_text(tmp_path / "sparse", tmp_path / "images")
    split = tmp_path / "test.txt"
    split.write_text("a.png\nz.png\n")
    err = _read_error(tmp_path, split_file=split)
    assert (err.path, err.line) == (split, 2) and "z.png" in err.message


def test_colmap_corrupt_model(tmp_path):
    make_colmap_text(tmp_path / "sparse", tmp_path / "images")
    (tmp_path / "sparse" / "cameras.txt").write_text("1 PINHOLE forty 30 1 2 3\n")
    err = _read_error(tmp_path)
    assert "cannot read COLMAP model" in err.message and err.path == tmp_path / "sparse"


def test_colmap_missing_image(tmp_path):
    make_colmap_text(tmp_path / "sparse", tmp_path / "images")
    (tmp_path / "images" / "b.png").unlink()
    err = _read_error(tmp_path, test_every=2)
    assert err.path == tmp_path / "images" / "b.png" and "not found" in err.message


def test_colmap_empty_test_split(tmp_path):
    make_colmap_text(tmp_path / "sparse", tmp_path / "images")
    split = tmp_path / "test.txt"
    split.write_text("# nothing\n")
    assert "no test frames" in _read_error(tmp_path, split_file=split).message


def test_colmap_test_every_must_be_sensible(tmp_path):
    make_colmap_text(tmp_path / "sparse", tmp_path / "images")
    with pytest.raises(ConfigError, match="test_every"):
        read_dataset(tmp_path, options=ReaderOptions(test_every=1))


# --- layouts and images -------------------------------------------------------------------


def test_unknown_layout(tmp_path):
    (tmp_path / "something.txt").write_text("hello\n")
    err = _error(detect_format, tmp_path)
    assert "unknown dataset layout" in err.message and "TrainSplit.txt" in err.message
    assert _error(read_dataset, tmp_path).path == tmp_path


def test_ambiguous_layout(tmp_path):
    make_7scenes(tmp_path)
    make_cambridge(tmp_path)
    assert "7scenes, cambridge" in _error(detect_format, tmp_path).message
    assert len(read_dataset(tmp_path, "cambridge")) == 5


def test_missing_root_and_unknown_format(tmp_path):
    assert "not found" in _error(read_dataset, tmp_path / "nope").message
    with pytest.raises(ConfigError, match="7scenes"):
        read_dataset(tmp_path, "kitti")


def test_wrong_format_forced(tmp_path):
    make_dsac(tmp_path)
    assert _error(read_dataset, tmp_path, "7scenes").path.name == "TrainSplit.txt"


def _frame(tmp_path: Path, depth_path: Path | None) -> Frame:
    return Frame(
        name="x",
        image_path=tmp_path / "x.png",
        world_from_cam=np.eye(4),
        K=np.eye(3),
        width=4,
        height=3,
        split="train",
        sequence="s",
        index=0,
        depth_path=depth_path,
    )


def test_bad_depth_images(tmp_path):
    assert "no depth image" in _error(load_depth_m, _frame(tmp_path, None)).message
    missing = tmp_path / "d.png"
    assert _error(load_depth_m, _frame(tmp_path, missing)).path == missing
    cv2.imwrite(str(missing), np.zeros((3, 4), np.uint8))
    assert "expected 16-bit" in _error(load_depth_m, _frame(tmp_path, missing)).message
    cv2.imwrite(str(missing), np.array([[65535, 0, 1500, 2]] * 3, np.uint16))
    depth = load_depth_m(_frame(tmp_path, missing))
    np.testing.assert_array_equal(depth[0], np.array([0, 0, 1.5, 0.002], np.float32))


def test_missing_image_in_load_rgb(tmp_path):
    assert "not found" in _error(load_rgb, tmp_path / "gone.png").message


def test_cli_renders_one_line_and_exit_code_1(seven):
    (seven / "seq-01" / "frame-000001.pose.txt").write_text(
        "1 0 0 0\n0 1 0 nan\n0 0 1 0\n0 0 0 1\n"
    )
    app = typer.Typer()

    @app.command()
    @handle_errors
    def read(root: Path) -> None:
        read_dataset(root)

    result = CliRunner().invoke(app, [str(seven)])
    assert result.exit_code == 1
    assert "Traceback" not in result.output
    assert "frame-000001.pose.txt:2: NaN or inf value" in " ".join(result.output.split())
