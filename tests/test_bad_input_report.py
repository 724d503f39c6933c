"""Bad input to `reloc report` (issue 13): a RUN or --gt file that is not text or not a
pose file, and malformed pose lines. Each case is one row; the checks every case makes
are in helpers/bad_input.py."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import torch

from helpers.bad_input import BAD_INPUT_BOX, digest, gt_poses, invoke, one_line, truncate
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


def _run_folder(box: BoxScene, tmp_path: Path) -> Path:
    """A RUN folder holding one pose file (box.txt) and its side file."""
    run = tmp_path / "runs"
    run.mkdir()
    gt_poses(box, run / "box.txt")
    (run / "box.txt.json").write_text("{}\n")
    return run


REPORT_OUTPUT_CASES = {
    # name: (option, the output, given the pose file, the run folder, the trained run)
    "--html over the pose file": ("--html", lambda p, run, box, t: p),
    "--html over its side file": ("--html", lambda p, run, box, t: p.with_name(p.name + ".json")),
    "--html over the scene file": ("--html", lambda p, run, box, t: box.path),
    "--html over the checkpoint of --model": ("--html", lambda p, run, box, t: t / "checkpoint.pt"),
    "--html over a pose file of a RUN folder": ("--html", lambda p, run, box, t: run / "box.txt"),
    "--plot over the pose file": ("--plot", lambda p, run, box, t: p),
}  # fmt: skip


@pytest.mark.parametrize("case", list(REPORT_OUTPUT_CASES))
def test_report_never_writes_over_an_input(
    case: str, box: BoxScene, trained: Path, tmp_path: Path
) -> None:
    """An output is never an input of the same command (issue 35, item 1)."""
    if case.startswith("--plot"):
        pytest.importorskip("matplotlib")
    option, target = REPORT_OUTPUT_CASES[case]
    name = "p.png" if option == "--plot" else "p.txt"  # a pose file may have any name
    poses = gt_poses(box, tmp_path / name)
    (tmp_path / f"{name}.json").write_text("{}\n")
    run = _run_folder(box, tmp_path)
    out = target(poses, run, box, trained)
    args = ["report", poses, run, "--scene", box.path, option, out]
    if option == "--html":
        args += ["--model", trained]
    before = {p: digest(p) for p in (box.path, trained, tmp_path)}
    one_line(invoke(*args), option, out, "this command reads")
    assert {p: digest(p) for p in (box.path, trained, tmp_path)} == before


def test_report_plot_and_html_are_two_files(box: BoxScene, tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    poses = gt_poses(box, tmp_path / "p.txt")
    out = tmp_path / "same.svg"
    args = ["report", poses, "--scene", box.path, "--plot", out, "--html", out]
    one_line(invoke(*args), "--plot and --html both name")
    assert not out.exists()


def _crafted_meta(run: Path) -> None:
    payload = torch.load(run / "checkpoint.pt", weights_only=True)
    payload["meta"]["image_height"] = 0
    torch.save(payload, run / "checkpoint.pt")


BROKEN_RUN_CASES = {
    "an empty folder": (lambda run: (run / "checkpoint.pt").unlink(), "no checkpoint found"),
    "a truncated checkpoint": (lambda run: truncate(run / "checkpoint.pt"), "not a readable"),
    "a text file as checkpoint": (lambda run: (run / "checkpoint.pt").write_text("hello\n"),
                                  "not a readable"),
    "a crafted image height": (_crafted_meta, "meta.image_height is 0"),
}  # fmt: skip


@pytest.mark.parametrize("case", list(BROKEN_RUN_CASES))
def test_report_model_with_a_broken_run_folder(
    case: str, box: BoxScene, run_copy: Path, tmp_path: Path
) -> None:
    """`report --html --model RUN` with a run folder gone bad: one line naming the
    checkpoint before any work (no table printed, no page written)."""
    damage, needle = BROKEN_RUN_CASES[case]
    damage(run_copy)
    poses = gt_poses(box, tmp_path / "p.txt")
    page = tmp_path / "r.html"
    result = invoke("report", poses, "--scene", box.path, "--html", page, "--model", run_copy)
    one_line(result, run_copy / "checkpoint.pt", needle)
    assert result.stdout.strip() == "" and not page.exists()
