"""`reloc map` on bad input: one line naming the file and exit code 1, before any COLMAP work.

(A killed run resumed is in test_map_synth.py, where there is a scene to map.)
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from reloc_cli.cli.app import app


def _map(*args: str):
    result = CliRunner().invoke(app, ["map", *map(str, args), "--quiet"])
    return result


def _one_error_line(result) -> str:
    assert result.exit_code == 1, result.output
    assert "Traceback" not in result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.output
    return lines[0]


def _texture(seed: int, w: int = 160, h: int = 120) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, (h, w, 3), dtype=np.uint8)


def _video(path: Path, frames: list[np.ndarray], fps: float = 10.0) -> Path:
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    assert writer.isOpened()
    for f in frames:
        writer.write(f)
    writer.release()
    return path


def test_missing_input(tmp_path):
    line = _one_error_line(_map(tmp_path / "nope.mp4", "--out", tmp_path / "out"))
    assert "nope.mp4: input not found" in line


def test_unreadable_video(tmp_path):
    bad = tmp_path / "holiday.mp4"
    bad.write_bytes(b"this is not a video\n" * 50)
    line = _one_error_line(_map(bad, "--out", tmp_path / "out"))
    assert "holiday.mp4: cannot open as a video" in line or "holds no frames" in line


def test_truncated_video(tmp_path):
    good = _video(tmp_path / "good.mp4", [_texture(i) for i in range(10)])
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(good.read_bytes()[:200])
    line = _one_error_line(_map(cut, "--out", tmp_path / "out"))
    assert "cut.mp4" in line and ("cannot open" in line or "no frames" in line)


def test_a_single_image_is_not_a_video(tmp_path):
    image = tmp_path / "one.png"
    cv2.imwrite(str(image), _texture(0))
    assert "single image" in _one_error_line(_map(image, "--out", tmp_path / "out"))


def test_all_black_video(tmp_path):
    black = _video(tmp_path / "black.mp4", [np.zeros((120, 160, 3), np.uint8)] * 30)
    line = _one_error_line(_map(black, "--out", tmp_path / "out", "--every", "1"))
    assert "black.mp4: all 30 sampled frames of the video are blank" in line


def test_video_with_too_few_usable_frames(tmp_path):
    still = _texture(1)
    video = _video(tmp_path / "still.mp4", [still] * 20)  # the camera never moves
    line = _one_error_line(_map(video, "--out", tmp_path / "out", "--every", "1"))
    assert "still.mp4: only 1 frames kept of 20 decoded" in line
    assert "19 near-duplicates" in line


def test_two_images(tmp_path):
    folder = tmp_path / "photos"
    folder.mkdir()
    for i in range(2):
        cv2.imwrite(str(folder / f"{i}.jpg"), _texture(i))
    line = _one_error_line(_map(folder, "--out", tmp_path / "out"))
    assert "photos: folder holds 2 images" in line and "at least 3" in line


def test_empty_folder(tmp_path):
    (tmp_path / "empty").mkdir()
    assert "folder holds 0 images" in _one_error_line(
        _map(tmp_path / "empty", "--out", tmp_path / "o")
    )


def test_one_image_of_another_size(tmp_path):
    folder = tmp_path / "photos"
    folder.mkdir()
    for i in range(5):
        cv2.imwrite(str(folder / f"img{i}.png"), _texture(i))
    cv2.imwrite(str(folder / "odd.png"), _texture(9, 200, 120))
    line = _one_error_line(_map(folder, "--out", tmp_path / "out"))
    assert "5 are 160x120, but odd.png (200x120)" in line and "--resize" in line


def test_undecodable_image_in_a_folder(tmp_path):
    folder = tmp_path / "photos"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"img{i}.png"), _texture(i))
    (folder / "img3.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 40)
    line = _one_error_line(_map(folder, "--out", tmp_path / "out"))
    assert "img3.png" in line


def test_all_black_photos(tmp_path):
    folder = tmp_path / "photos"
    folder.mkdir()
    for i in range(4):
        cv2.imwrite(str(folder / f"img{i}.png"), np.zeros((120, 160, 3), np.uint8))
    line = _one_error_line(_map(folder, "--out", tmp_path / "out"))
    assert "4 of 4 images are blank" in line


def test_out_that_is_not_a_map(tmp_path):
    folder = tmp_path / "photos"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"img{i}.png"), _texture(i))
    out = tmp_path / "thesis"
    out.mkdir()
    (out / "chapter1.tex").write_text("precious")
    line = _one_error_line(_map(folder, "--out", out))
    assert "not a `reloc map` dataset, refusing" in line
    assert (out / "chapter1.tex").read_text() == "precious"


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--fps", "2", "--every", "3"], "pass --fps or --every, not both"),
        (
            ["--scale", "2", "--align-to", "x.txt"],
            "pass one of --scale, --known-distance, --align-to",
        ),
        (["--camera-model", "KANNALA"], "--camera-model must be one of"),
        (["--mapper", "hierarchical"], "--mapper must be one of"),
        (["--focal", "-3"], "--focal must be a positive number"),
        (["--scale", "0"], "--scale must be a positive number"),
        (["--max-frames", "2"], "--max-frames must be at least 3"),
        (["--vocab-tree", "missing.bin"], "missing.bin: vocabulary tree file not found"),
    ],
)
def test_bad_options(tmp_path, args, message):
    video = _video(tmp_path / "v.mp4", [_texture(i) for i in range(4)])
    assert message in _one_error_line(_map(video, "--out", tmp_path / "out", *args))


def test_localize_camera_needs_a_map(tmp_path):
    image = tmp_path / "q.png"
    cv2.imwrite(str(image), _texture(0))
    model = tmp_path / "run"
    model.mkdir()
    result = CliRunner().invoke(
        app,
        [
            "localize",
            str(image),
            "--camera",
            str(tmp_path),
            "--model",
            str(model),
            "--out",
            str(tmp_path / "p.txt"),
        ],
    )
    assert "no map.json: not a dataset written by `reloc map`" in _one_error_line(result)


# --- issue 35: noise around the one line, options and files checked before any work ---


def test_a_text_file_named_mp4_is_one_line_without_ffmpeg_noise(tmp_path, capfd):
    """FFmpeg (inside OpenCV) printed "moov atom not found" straight to fd 2."""
    bad = tmp_path / "holiday.mp4"
    bad.write_text("this is not a video\n")
    capfd.readouterr()
    line = _one_error_line(_map(bad, "--out", tmp_path / "out"))
    assert "holiday.mp4: cannot open as a video" in line
    assert capfd.readouterr().err == ""


def test_three_identical_photos_are_one_line_without_colmap_noise(tmp_path, capfd):
    """COLMAP logged three ERROR lines (glog, fd 2) before reloc's own line."""
    folder = tmp_path / "photos"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"img{i}.png"), _texture(0))
    capfd.readouterr()
    line = _one_error_line(_map(folder, "--out", tmp_path / "out"))
    assert "registered in the largest model" in line
    assert capfd.readouterr().err == ""


def test_files_that_are_not_photos_are_skipped(tmp_path):
    """Notes, sidecars and sub-folders beside the photos are not counted as images."""
    from reloc_cli.mapping.source import scan_folder

    folder = tmp_path / "photos"
    (folder / "sub").mkdir(parents=True)
    for i in range(3):
        cv2.imwrite(str(folder / f"img{i}.jpg"), _texture(i))
    cv2.imwrite(str(folder / "sub" / "inner.jpg"), _texture(5))
    for name in ("notes.txt", ".DS_Store", "img0.xmp", "Thumbs.db"):
        (folder / name).write_bytes(b"\0\1 not a photo")
    assert [p.name for p in scan_folder(folder, False).images] == [
        "img0.jpg",
        "img1.jpg",
        "img2.jpg",
    ]
    (folder / "img2.jpg").unlink()
    line = _one_error_line(_map(folder, "--out", tmp_path / "out"))
    assert "photos: folder holds 2 images" in line  # the other files are not images


def test_mixed_sizes_pass_with_resize(tmp_path):
    from reloc_cli.mapping.source import scan_folder

    folder = tmp_path / "photos"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"img{i}.png"), _texture(i))
    cv2.imwrite(str(folder / "odd.png"), _texture(9, 200, 150))
    info = scan_folder(folder, allow_mixed_sizes=True)
    assert sorted(set(info.sizes)) == [(160, 120), (200, 150)]


def _photos(tmp_path: Path, n: int = 3) -> Path:
    folder = tmp_path / "photos"
    folder.mkdir(parents=True)
    for i in range(n):
        cv2.imwrite(str(folder / f"img{i}.png"), _texture(i))
    return folder


KNOWN_DISTANCE_CASES = {
    "a negative distance": (["img0.png", "img1.png", " -1"], "--known-distance must be"),
    "a zero distance": (["img0.png", "img1.png", "0"], "--known-distance must be"),
    "NaN": (["img0.png", "img1.png", "nan"], "--known-distance must be"),
    "infinity": (["img0.png", "img1.png", "inf"], "--known-distance must be"),
    "one image twice": (["img0.png", "img0.png", "2"], "two different images"),
}


@pytest.mark.parametrize("case", list(KNOWN_DISTANCE_CASES))
def test_bad_known_distance(tmp_path, case):
    """Checked with the options (they used to fail after the whole SfM)."""
    values, message = KNOWN_DISTANCE_CASES[case]
    out = tmp_path / "out"
    line = _one_error_line(_map(_photos(tmp_path), "--out", out, "--known-distance", *values))
    assert message in line and not out.exists()


def test_known_distance_takes_three_values(tmp_path):
    """IMG_A IMG_B METRES after the flag: the options parse (the photos are what fails)."""
    line = _one_error_line(
        _map(_photos(tmp_path, 2), "--out", tmp_path / "o", "--known-distance", "a", "b", "2.5")
    )
    assert "folder holds 2 images" in line
    result = _map(_photos(tmp_path / "x"), "--out", tmp_path / "o", "--known-distance", "a", "b",
                  "far")  # fmt: skip
    assert result.exit_code == 2 and "Traceback" not in result.output  # Typer's usage error


@pytest.mark.parametrize("value", ["nan", "inf", " -2"])
def test_bad_scale(tmp_path, value):
    line = _one_error_line(_map(_photos(tmp_path), "--out", tmp_path / "o", "--scale", value))
    assert "--scale must be a positive number" in line


ALIGN_TO_CASES = {
    "a missing file": (None, "positions file not found"),
    "a binary file": (lambda p: p.write_bytes(bytes(range(256))), "binary"),
    "a line of three fields": (lambda p: p.write_text("img0.png 1 2\n"), ":1: expected 'NAME X Y Z'"),
    "a line that is not numbers": (lambda p: p.write_text("img0.png a b c\n"), ":1: not a number"),
    "NaN in a position": (lambda p: p.write_text("img0.png nan 0 0\n"), ":1: NaN or inf"),
    "one image twice": (lambda p: p.write_text("img0.png 0 0 0\nimg0.png 1 0 0\n"), ":2:"),
    "an empty file": (lambda p: p.write_text("# nothing\n"), "lists no images"),
}  # fmt: skip


@pytest.mark.parametrize("case", list(ALIGN_TO_CASES))
def test_bad_align_to_file(tmp_path, case):
    """Read before any work (it used to be read after the whole SfM)."""
    write, message = ALIGN_TO_CASES[case]
    positions = tmp_path / "positions.txt"
    if write is not None:
        write(positions)
    out = tmp_path / "out"
    line = _one_error_line(_map(_photos(tmp_path), "--out", out, "--align-to", positions))
    assert "positions.txt" in line and message in line
    assert not (out / "map-work").exists()
