"""Bad input to `reloc report` (issue 13): a RUN or --gt file that is not text or not a
pose file, and malformed pose lines. Each case is one row; the checks every case makes
are in helpers/bad_input.py."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from helpers.bad_input import BAD_INPUT_BOX, gt_poses, invoke, one_line
from helpers.box_scene import BoxScene

BOX_OPTIONS = BAD_INPUT_BOX  # the box fixture's room: the one `trained` was trained on


NOT_TEXT_CASES = {
    "binary RUN": ("run", lambda p, box, run: p.write_bytes(bytes(range(256)) * 4), "binary data"),
    "latin-1 RUN": (
        "run",
        lambda p, box, run: p.write_bytes(b"# poses\ncaf\xe9 1 0 0 0 0 0 0\n"),
        "not UTF-8 text (byte 0xe9)",
    ),
    "latin-1 --gt": (
        "gt",
        lambda p, box, run: p.write_bytes(b"caf\xe9 1 0 0 0 0 0 0\n"),
        "not UTF-8 text",
    ),
    "scene file as RUN": (
        "run",
        lambda p, box, run: shutil.copyfile(box.path, p),
        "not a pose file: a reloc scene file (pass it with --scene)",
    ),
    "checkpoint as RUN": (
        "run",
        lambda p, box, run: shutil.copyfile(run / "checkpoint.pt", p),
        "not a pose file: a torch checkpoint",
    ),
}


@pytest.mark.parametrize("case", list(NOT_TEXT_CASES))
def test_report_says_what_a_file_is_not(
    case: str, box: BoxScene, trained: Path, tmp_path: Path
) -> None:
    role, write, needle = NOT_TEXT_CASES[case]
    bad = tmp_path / "bad.txt"
    write(bad, box, trained)
    if role == "run":
        args = ["report", bad, "--scene", box.path]
    else:
        args = ["report", gt_poses(box, tmp_path / "poses.txt"), "--gt", bad]
    one_line(invoke(*args), bad, needle)


POSE_LINE_CASES = {
    "a field missing": ("{name} 1 0 0 0 0 0 0 10 1.0\n", "expected 11 fields", 2),
    "an unknown status": ("{name} 1 0 0 0 0 0 0 10 1.0 weird\n", "unknown status 'weird'", 2),
    "nine fields": ("{name} 1 0 0 0 0 0 0 10\n", "got 9", 2),
}


@pytest.mark.parametrize("case", list(POSE_LINE_CASES))
def test_report_pose_lines_name_file_and_line(case: str, box: BoxScene, tmp_path: Path) -> None:
    text, needle, line = POSE_LINE_CASES[case]
    name = next(f.name for f in box.scene.frames if f.split == "test")
    bad = tmp_path / "bad.txt"
    bad.write_text("# header\n" + text.format(name=name))
    one_line(invoke("report", bad, "--scene", box.path), f"{bad}:{line}", needle)
