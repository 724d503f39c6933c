"""The report's figures against values worked out by hand.

The hand-worked case (offsets are exact by construction; "within" is strict <):

scene alpha (4 test frames)          scene beta (3 test frames)
  a1  1 cm, 1 deg                      b1  3 cm, 4 deg
  a2  2 cm, 7 deg                      b2  1 cm, 1 deg
  a3  6 cm, 3 deg                      b3  missing from the run
  a4  failed (solver)

within 5cm/5deg: alpha a1 -> 1/4 = 25.0 %; beta b1, b2 -> 2/3 = 66.7 %;
  Complete pools 3/7 = 42.9 % (the mean of the scenes would be 45.8 %).
within 2cm/2deg: alpha 1/4 = 25.0 %, beta 1/3 = 33.3 %, Complete 2/7 = 28.6 %.
within 10cm/10deg: alpha 3/4 = 75.0 %, beta 2/3 = 66.7 %, Complete 5/7 = 71.4 %.
medians (failures = inf, sorted last; even counts average the middle two):
  alpha t [1, 2, 6, inf] -> 4 cm,  r [1, 3, 7, inf] -> 5 deg
  beta  t [1, 3, inf]    -> 3 cm,  r [1, 4, inf]    -> 4 deg
  Complete t [1, 1, 2, 3, 6, inf, inf] -> 3 cm, r [1, 1, 3, 4, 7, inf, inf] -> 4 deg
"""

from __future__ import annotations

import csv
import io
import json
import math
import sys

import numpy as np
import pytest

from helpers.report_case import ALPHA, BETA, THRESHOLDS, config, make_case, write_case
from reloc_cli.cli.report_table import render_report
from reloc_cli.errors import ConfigError, InputError, SceneFileError
from reloc_cli.evaluation import (
    COMPLETE,
    FrameError,
    ReportConfig,
    build_report,
    frame_errors,
    median,
    parse_threshold,
    parse_thresholds,
    summarize,
)
from reloc_cli.evaluation.plots import write_error_plot
from reloc_cli.evaluation.summary import with_default
from reloc_cli.localization.pose_file import PoseRecord, write_pose_file


def case_errors() -> list[FrameError]:
    gt, records = make_case()
    return frame_errors(records["alpha"], gt["alpha"], "alpha") + frame_errors(
        records["beta"], gt["beta"], "beta"
    )


# --- frame errors ---------------------------------------------------------------------------


def test_frame_errors_recover_the_offsets_and_mark_failures():
    errs = {e.name: e for e in case_errors()}
    assert list(errs) == ["a1", "a2", "a3", "a4", "b1", "b2", "b3"]
    for name, off in {**ALPHA, **BETA}.items():
        if off is None:
            continue
        assert errs[name].t_err_m == pytest.approx(off[0] / 100.0, abs=1e-9)
        assert errs[name].r_err_deg == pytest.approx(off[1], abs=1e-6)
        assert not errs[name].failed
    assert errs["a4"].failed and errs["a4"].reason == "too-few-inliers"
    assert math.isinf(errs["a4"].t_err_m) and math.isinf(errs["a4"].r_err_deg)
    assert errs["b3"].failed and errs["b3"].missing and errs["b3"].reason == "missing"
    assert not errs["a4"].missing


def test_frame_errors_reject_names_outside_the_ground_truth(tmp_path):
    gt, records = make_case()
    path = tmp_path / "alpha.txt"
    write_pose_file(path, records["alpha"] + [PoseRecord("zz", np.eye(4), 5, 1.0)])
    from reloc_cli.localization.pose_file import read_pose_file

    with pytest.raises(InputError) as exc:
        frame_errors(read_pose_file(path), gt["alpha"], "alpha", source=path)
    # 2 header lines, 4 records, then zz on line 7
    assert str(exc.value).startswith(f"{path}:7: frame 'zz'")
    kept = frame_errors(read_pose_file(path), gt["alpha"], "alpha", source=path, allow_extra=True)
    assert [e.name for e in kept] == list(ALPHA)


def test_frame_errors_reject_a_name_listed_twice(tmp_path):
    gt, records = make_case()
    path = tmp_path / "alpha.txt"
    write_pose_file(path, [*records["alpha"], records["alpha"][0]])
    from reloc_cli.localization.pose_file import read_pose_file

    with pytest.raises(InputError, match=r"alpha.txt:7: frame 'a1' is listed twice"):
        frame_errors(read_pose_file(path), gt["alpha"], "alpha", source=path)


# --- medians and summaries -------------------------------------------------------------------


def test_median_counts_failures_as_infinite():
    inf = math.inf
    assert median([1.0, 3.0, inf]) == 3.0
    assert median([3.0, inf, 1.0, 2.0]) == 2.5
    assert median([1.0, inf]) == inf
    assert median([inf, inf, inf]) == inf
    assert median([7.0]) == 7.0
    assert math.isnan(median([]))


def test_summary_matches_the_hand_worked_case():
    summary = summarize(case_errors(), THRESHOLDS)
    assert [t.label for t in summary.thresholds] == ["5cm,5deg", "2cm,2deg", "10cm,10deg"]
    alpha, beta = summary.scene("alpha"), summary.scene("beta")
    complete = summary.complete
    assert (alpha.frames, alpha.failed, alpha.missing) == (4, 1, 0)
    assert (beta.frames, beta.failed, beta.missing) == (3, 1, 1)
    assert (complete.frames, complete.failed, complete.missing) == (7, 2, 1)
    assert alpha.within == (1, 1, 3)
    assert beta.within == (2, 1, 2)
    assert complete.within == (3, 2, 5)
    assert alpha.within_pct(0) == pytest.approx(25.0)
    assert beta.within_pct(0) == pytest.approx(200 / 3)
    assert complete.within_pct(0) == pytest.approx(300 / 7)  # 42.857 %
    assert complete.within_pct(1) == pytest.approx(200 / 7)
    assert complete.within_pct(2) == pytest.approx(500 / 7)
    assert alpha.median_t_m == pytest.approx(0.04) and alpha.median_r_deg == pytest.approx(5.0)
    assert beta.median_t_m == pytest.approx(0.03) and beta.median_r_deg == pytest.approx(4.0)
    assert complete.median_t_m == pytest.approx(0.03)
    assert complete.median_r_deg == pytest.approx(4.0)


def test_complete_pools_frames_rather_than_averaging_scenes():
    summary = summarize(case_errors(), THRESHOLDS)
    mean_of_scenes = np.mean([s.within_pct(0) for s in summary.scenes])
    assert mean_of_scenes == pytest.approx((25.0 + 200 / 3) / 2)  # 45.8 %
    assert summary.complete.within_pct(0) == pytest.approx(300 / 7)  # 42.9 %
    assert abs(summary.complete.within_pct(0) - mean_of_scenes) > 2.0
    assert summary.complete.scene == COMPLETE


def test_thresholds_are_strict_and_need_both_errors():
    errs = [
        FrameError("s", "on-the-line", 0.05, 1.0, False),
        FrameError("s", "rotation-off", 0.01, 5.5, False),
        FrameError("s", "good", 0.049, 4.9, False),
    ]
    assert summarize(errs, with_default([])).complete.within == (1,)


# --- thresholds --------------------------------------------------------------------------------


def test_parse_threshold_units():
    t = parse_threshold("2cm,2deg")
    assert (t.t_m, t.r_deg, t.label, t.display) == (0.02, 2.0, "2cm,2deg", "2cm, 2°")
    assert parse_threshold("25mm,2.5deg").t_m == pytest.approx(0.025)
    assert parse_threshold("0.5m,10°").label == "0.5m,10deg"
    assert [t.label for t in parse_thresholds(["2cm,2deg 10cm,10deg", "2cm,2deg;1m,1deg"])] == [
        "2cm,2deg",
        "10cm,10deg",
        "1m,1deg",
    ]
    assert [t.label for t in with_default(parse_thresholds(["50mm,5deg"]))] == ["5cm,5deg"]


@pytest.mark.parametrize(
    "token", ["2cm", "2,2", "2cm;2deg", "2cm,2rad", "-2cm,2deg", "0cm,2deg", "2 cm,2deg", "cm,deg"]
)
def test_parse_threshold_rejects_bad_tokens(token):
    with pytest.raises(ConfigError, match="bad threshold"):
        parse_thresholds([token])


# --- build_report from scene files and ground-truth pose files ----------------------------------


@pytest.fixture
def case(tmp_path):
    run, loader = write_case(tmp_path)
    return tmp_path, run, loader


def test_build_report_from_scene_files(case):
    root, run, loader = case
    report = build_report(config(root, run), scene_loader=loader)
    assert report.scenes == ("alpha", "beta") and report.split == "test"
    (r,) = report.runs
    assert r.label == "runA"
    assert [p.name for p in r.sources] == ["alpha.txt", "beta.txt"]  # log.txt skipped
    assert r.summary.complete.within == (3, 2, 5)
    assert r.summary.scene("beta").missing == 1
    assert any("beta: 1 of 3 test frames missing" in n for n in r.notes)


def test_build_report_from_gt_pose_files_matches_scene_files(case):
    root, run, loader = case
    from_scenes = build_report(config(root, run), scene_loader=loader)
    gt_files = (root / "gt" / "alpha.txt", root / "gt" / "beta.txt")
    from_gt = build_report(config(root, run, scenes=(), gt_files=gt_files))
    assert from_gt.split is None
    got, want = from_gt.runs[0].summary, from_scenes.runs[0].summary
    for a, b in zip([*got.scenes, got.complete], [*want.scenes, want.complete], strict=True):
        assert (a.scene, a.frames, a.failed, a.missing, a.within) == (
            b.scene,
            b.frames,
            b.failed,
            b.missing,
            b.within,
        )
        # the pose file stores 9 decimals
        assert a.median_t_m == pytest.approx(b.median_t_m, abs=1e-7)
        assert a.median_r_deg == pytest.approx(b.median_r_deg, abs=1e-5)


def test_build_report_finds_scenes_through_side_files(case):
    root, run, loader = case
    report = build_report(config(root, run, scenes=()), scene_loader=loader)
    assert report.scenes == ("alpha", "beta")
    assert report.runs[0].summary.complete.within[0] == 3


def test_run_without_a_scene_counts_all_its_frames_as_failed(case):
    root, run, loader = case
    report = build_report(
        ReportConfig(runs=(run / "alpha.txt",), scenes=(root / "alpha.h5", root / "beta.h5")),
        scene_loader=loader,
    )
    (r,) = report.runs
    assert r.label == "alpha"
    beta = r.summary.scene("beta")
    assert (beta.frames, beta.failed, beta.missing, beta.within) == (3, 3, 3, (0,))
    assert r.summary.complete.within == (1,)  # only a1 of 7 frames
    assert any("beta: no pose file" in n for n in r.notes)


def test_frames_of_another_split_are_an_error_naming_the_line(case):
    root, run, loader = case
    with (run / "alpha.txt").open("a") as fh:
        fh.write("alpha-train0 1 0 0 0 0 0 0 10 1.0 ok\n")
    with pytest.raises(InputError) as exc:
        build_report(config(root, run), scene_loader=loader)
    msg = str(exc.value)
    assert msg.startswith(f"{run / 'alpha.txt'}:7: frame 'alpha-train0'")
    assert "'train' frame" in msg and "--allow-extra" in msg
    report = build_report(config(root, run, allow_extra=True), scene_loader=loader)
    assert report.runs[0].summary.complete.frames == 7
    assert any("ignored 1 frames" in n for n in report.runs[0].notes)


def test_split_mismatch_with_the_side_file_is_an_error(case):
    root, run, loader = case
    with pytest.raises(ConfigError, match=r"'test' split, the report scores 'train'"):
        build_report(config(root, run, split="train"), scene_loader=loader)


def test_unassignable_pose_file_is_an_error(case):
    root, run, loader = case
    (run / "alpha.txt.json").unlink()
    (run / "alpha.txt").rename(run / "mystery.txt")
    with pytest.raises(ConfigError, match=r"mystery.txt: cannot tell which scene"):
        build_report(config(root, run), scene_loader=loader)


def test_labels(case, tmp_path):
    root, run, _ = case
    gt = (root / "gt" / "alpha.txt",)
    for sub in ("a", "b"):
        (tmp_path / sub).mkdir()
        (tmp_path / sub / "poses.txt").write_bytes((run / "alpha.txt").read_bytes())
    runs = (tmp_path / "a" / "poses.txt", tmp_path / "b" / "poses.txt", run / "alpha.txt")
    report = build_report(ReportConfig(runs=runs, gt_files=gt))
    assert [r.label for r in report.runs] == ["a/poses", "b/poses", "alpha"]
    named = build_report(ReportConfig(runs=runs, gt_files=gt, labels=("x", "y", "z")))
    assert [r.label for r in named.runs] == ["x", "y", "z"]
    assert named.runs[0].summary == named.runs[2].summary
    with pytest.raises(ConfigError, match="runs share a label"):
        build_report(ReportConfig(runs=(run, run), gt_files=gt))
    with pytest.raises(ConfigError, match="--labels gives 1 labels for 2 runs"):
        build_report(ReportConfig(runs=(run, run), gt_files=gt, labels=("x",)))
    with pytest.raises(ConfigError, match="--labels are not unique"):
        build_report(ReportConfig(runs=(run, run), gt_files=gt, labels=("x", "x")))


def test_bad_inputs(case, tmp_path):
    root, run, loader = case
    with pytest.raises(InputError, match="run not found"):
        build_report(ReportConfig(runs=(root / "nope.txt",)), scene_loader=loader)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match="no pose files in run folder"):
        build_report(ReportConfig(runs=(empty,), scenes=(root / "alpha.h5",)), scene_loader=loader)
    not_h5 = tmp_path / "scene.h5.txt"
    not_h5.write_text("hello")
    with pytest.raises(SceneFileError, match="not an HDF5 file"):
        build_report(ReportConfig(runs=(run,), scenes=(not_h5,)), scene_loader=loader)
    with pytest.raises(ConfigError, match="given twice"):
        build_report(
            ReportConfig(
                runs=(run,), scenes=(root / "alpha.h5",), gt_files=(root / "gt" / "alpha.txt",)
            ),
            scene_loader=loader,
        )


# --- rendering -----------------------------------------------------------------------------------


@pytest.fixture
def report(case):
    root, run, loader = case
    return build_report(config(root, run), scene_loader=loader)


def test_table_cells_follow_the_paper(report):
    text = render_report(report, "table")
    lines = {line.split()[1]: line for line in text.splitlines() if line.startswith("│")}
    assert "25.0% (4cm, 5.0°)" in lines["alpha"]
    assert "66.7% (3cm, 4.0°)" in lines["beta"]
    assert "42.9% (3cm, 4.0°)" in lines["Complete"]
    assert "2 (1 missing) / 7" in lines["Complete"]
    assert "28.6%" in lines["Complete"] and "71.4%" in lines["Complete"]
    assert "5cm, 5° (median error), test split" in text


def test_markdown_table_shape(report):
    text = render_report(report, "markdown")
    table = [line for line in text.splitlines() if line.startswith("|")]
    assert len(table) == 2 + 3  # header, separator, alpha, beta, Complete
    widths = {len(line.strip("|").split("|")) for line in table}
    assert widths == {5}  # Scene, runA, two extra thresholds, failed
    assert table[0] == "| Scene | runA | runA 2cm, 2° | runA 10cm, 10° | runA not localized |"
    assert table[1] == "|:---|---:|---:|---:|---:|"
    assert table[4] == "| Complete | 42.9% (3cm, 4.0°) | 28.6% | 71.4% | 2 (1 missing) / 7 |"
    assert "- runA: beta: 1 of 3 test frames missing" in text


def test_csv_rows(report):
    rows = list(csv.DictReader(io.StringIO(render_report(report, "csv"))))
    assert [(r["run"], r["scene"]) for r in rows] == [
        ("runA", "alpha"),
        ("runA", "beta"),
        ("runA", "Complete"),
    ]
    complete = rows[2]
    assert (complete["frames"], complete["failed"], complete["missing"]) == ("7", "2", "1")
    assert float(complete["pct_5cm_5deg"]) == pytest.approx(300 / 7)
    assert float(complete["pct_10cm_10deg"]) == pytest.approx(500 / 7)
    assert float(rows[0]["median_t_cm"]) == pytest.approx(4.0)


def test_json_parses_back(report):
    data = json.loads(render_report(report, "json"))
    (run,) = data["runs"]
    assert data["scenes"] == ["alpha", "beta"]
    assert [t["label"] for t in data["thresholds"]] == ["5cm,5deg", "2cm,2deg", "10cm,10deg"]
    assert run["complete"]["within"] == {"5cm,5deg": 3, "2cm,2deg": 2, "10cm,10deg": 5}
    assert run["scenes"][1]["median_r_deg"] == pytest.approx(4.0)
    assert run["complete"]["failed"] == 2


def test_json_writes_infinite_medians_as_null():
    errs = [FrameError("s", "x", math.inf, math.inf, True, "missing")] * 2
    from reloc_cli.evaluation.report import Report, RunReport

    thr = with_default([])
    rep = Report(thr, ("s",), None, (RunReport("r", (), tuple(errs), summarize(errs, thr), ()),))
    data = json.loads(render_report(rep, "json"))
    assert data["runs"][0]["complete"]["median_t_cm"] is None
    assert "0.0% (inf, inf)" in render_report(rep, "markdown")


def test_unknown_format(report):
    with pytest.raises(ConfigError, match="choose one of table, markdown, csv, json"):
        render_report(report, "html")


# --- plots -----------------------------------------------------------------------------------------


def test_plot_is_written_atomically(report, tmp_path):
    out = tmp_path / "plots" / "errors.png"
    assert write_error_plot(report, out) == out
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in out.parent.iterdir()] == ["errors.png"]  # no temp file left
    with pytest.raises(ConfigError, match="cannot write a plot as 'xyz'"):
        write_error_plot(report, tmp_path / "errors.xyz")


def test_missing_matplotlib_gives_the_install_hint(report, tmp_path, monkeypatch):
    for mod in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.setitem(sys.modules, mod, None)
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(ConfigError) as exc:
        write_error_plot(report, tmp_path / "errors.png")
    assert "pip install 'reloc-cli[plot]'" in str(exc.value)
    assert "\n" not in str(exc.value)
    assert not (tmp_path / "errors.png").exists()


def test_cumulative_share_never_reaches_failures():
    from reloc_cli.evaluation.plots import cumulative_share

    grid = np.array([0.0, 1.0, 2.0, 3.0, 100.0])
    share = cumulative_share(np.array([1.0, 3.0, math.inf]), grid)
    np.testing.assert_allclose(share, [0.0, 100 / 3, 100 / 3, 200 / 3, 200 / 3])


def test_translation_cells_switch_units_at_the_extremes():
    from reloc_cli.evaluation.render import format_cm

    assert [format_cm(t) for t in (0.004, 0.02, 1.234, 9.99, 155.58)] == [
        "0.4cm", "2cm", "123cm", "999cm", "155.6m",
    ]  # fmt: skip
    assert format_cm(float("inf")) == "inf"
