"""`reloc report` through CliRunner: the hand-worked case of test_report.py, and bad input."""

from __future__ import annotations

import functools
import json
import sys

import h5py
import pytest
from typer.testing import CliRunner

from helpers import cli
from helpers.report_case import write_case
from reloc_cli.cli.app import app
from reloc_cli.cli.common import Loaders


@pytest.fixture
def case(tmp_path):
    """The hand-worked case: its root, run folder, and `reloc report` over it (the scene
    files are HDF5 stand-ins, read by the stand-in loader the command is given)."""
    run, loader = write_case(tmp_path)
    return tmp_path, run, functools.partial(invoke, loaders=Loaders(scene=loader))


def invoke(*args: str, loaders: Loaders | None = None):
    return CliRunner().invoke(app, ["report", *map(str, args)], obj=loaders)


def one_error_line(result) -> str:
    line = cli.one_error_line(result)
    assert line.startswith("error: ")
    return line


def test_report_against_a_ground_truth_pose_file(case):
    root, run, report = case
    result = report(run / "alpha.txt", "--gt", root / "gt" / "alpha.txt")
    assert result.exit_code == 0, result.output
    complete = next(line for line in result.stdout.splitlines() if "Complete" in line)
    assert "25.0% (4cm, 5.0°)" in complete  # alpha alone: a1 of 4 frames
    assert "1 / 4" in complete


def test_report_two_runs_two_scenes_as_json(case):
    root, run, report = case
    result = report(
        run, run / "beta.txt", "--scene", root / "alpha.h5", "--scene", root / "beta.h5",
        "--thresholds", "2cm,2deg", "10cm,10deg", "--labels", "full,beta-only", "--format", "json",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    full, beta_only = data["runs"]
    assert (full["label"], beta_only["label"]) == ("full", "beta-only")
    assert [t["label"] for t in data["thresholds"]] == ["5cm,5deg", "2cm,2deg", "10cm,10deg"]
    assert full["complete"]["within"] == {"5cm,5deg": 3, "2cm,2deg": 2, "10cm,10deg": 5}
    # beta-only has no alpha poses: b1, b2 within 5cm/5° out of all 7 frames
    assert beta_only["complete"]["within"]["5cm,5deg"] == 2
    assert beta_only["scenes"][0]["missing"] == 4
    assert any("alpha: no pose file" in n for n in beta_only["notes"])


def test_report_markdown_and_csv_from_side_files(case):
    _root, run, report = case
    md = report(run, "--format", "markdown")  # scene files found through the side files
    assert md.exit_code == 0, md.output
    assert "| Complete | 42.9% (3cm, 4.0°) | 2 (1 missing) / 7 |" in md.stdout
    csv_out = report(run, "--format", "csv")
    assert csv_out.exit_code == 0, csv_out.output
    assert [line.split(",")[1] for line in csv_out.stdout.splitlines()] == [
        "scene",
        "alpha",
        "beta",
        "Complete",
    ]


def test_report_writes_a_plot(case):
    root, run, report = case
    out = root / "errors.png"
    result = report(run, "--plot", out, "--format", "csv")
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[:4] == b"\x89PNG"
    assert result.stdout.startswith("run,scene,")  # the "wrote" line goes to stderr


def test_report_without_matplotlib(case, monkeypatch):
    root, run, report = case
    for mod in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.setitem(sys.modules, mod, None)
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    line = one_error_line(report(run, "--plot", root / "errors.png"))
    assert "pip install 'reloc-cli[plot]'" in line
    assert not (root / "errors.png").exists()


def test_missing_run_file(case):
    root, _, report = case
    line = one_error_line(report(root / "nope.txt", "--gt", root / "gt" / "alpha.txt"))
    assert "nope.txt: run not found" in line


def test_malformed_pose_line_names_file_and_line(case):
    root, _run, report = case
    bad = root / "bad.txt"
    bad.write_text("# comment\na1 1 0 0 0 0 0 0 10 1.0 ok\na2 1 0 zero 0 0 0 0 10 1.0 ok\n")
    line = one_error_line(report(bad, "--gt", root / "gt" / "alpha.txt"))
    assert f"{bad}:3: unparsable number" in line


def test_scene_file_of_the_wrong_kind(case):
    root, run, report = case
    not_h5 = root / "scene.h5"
    not_h5.write_text("this is not HDF5\n")
    line = one_error_line(report(run / "alpha.txt", "--scene", not_h5))
    assert f"{not_h5}: not an HDF5 file" in line


def test_bad_options(case):
    root, run, report = case
    gt = ("--gt", root / "gt" / "alpha.txt")
    assert "bad threshold '2cm,2rad'" in one_error_line(
        report(run / "alpha.txt", *gt, "--thresholds", "2cm,2rad")
    )
    assert "choose one of table, markdown, csv, json" in one_error_line(
        report(run / "alpha.txt", *gt, "--format", "html")
    )
    assert "looks like a threshold: pass it with --thresholds" in one_error_line(
        report(run / "alpha.txt", "2cm,2deg", *gt)
    )
    assert "--labels gives 2 labels for 1 runs" in one_error_line(
        report(run / "alpha.txt", *gt, "--labels", "a,b")
    )


def test_real_scene_file_round_trip(tmp_path):
    """With the real scene writer and reader (skips until reloc_cli.scene.io lands)."""
    io = pytest.importorskip("reloc_cli.scene.io")
    run, stand_in = write_case(tmp_path)
    for name in ("alpha", "beta"):
        path = tmp_path / f"{name}.h5"
        path.unlink()
        io.save_scene(path, stand_in(path))
    result = invoke(run, "--format", "json")
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["runs"][0]["complete"]["within"]["5cm,5deg"] == 3
    with h5py.File(tmp_path / "beta.h5", "r+") as fh:
        fh.attrs["schema_version"] = 999
    line = one_error_line(
        invoke(run, "--scene", tmp_path / "alpha.h5", "--scene", tmp_path / "beta.h5")
    )
    assert "beta.h5" in line and "schema version 999" in line
