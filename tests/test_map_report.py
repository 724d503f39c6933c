"""`reloc report` on a scene in arbitrary map units: medians in map units, no 5cm/5°,
one warning; a metric scene next to it keeps its usual cells."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from reloc_cli.cli.app import app
from reloc_cli.cli.report_table import render_report
from reloc_cli.data.frame import Frame
from reloc_cli.evaluation.html_accuracy import accuracy_table
from reloc_cli.evaluation.report import ReportConfig, build_report
from reloc_cli.localization.pose_file import PoseRecord, write_pose_file
from reloc_cli.scene.data import CovisibilityTable, SceneData
from reloc_cli.scene.io import save_scene


def _scene(root: Path, name: str, units: str | None) -> tuple[Path, dict[str, np.ndarray]]:
    frames, truth = [], {}
    for i in range(4):
        world_from_cam = np.eye(4)
        world_from_cam[:3, 3] = [i, 0.0, 0.0]
        frames.append(
            Frame(
                name=f"f{i}.png",
                image_path=root / f"f{i}.png",
                world_from_cam=world_from_cam,
                K=np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]]),
                width=100,
                height=80,
                split="test" if i else "train",
                sequence="seq-0",
                index=i,
            )
        )
        if i:
            truth[f"f{i}.png"] = np.linalg.inv(world_from_cam)
    provenance = {"neighbours": 0} | ({"units": units} if units else {})
    scene = SceneData(
        name=name,
        root=root,
        frames=frames,
        neighbour_offsets_F1=np.zeros(5, np.int64),
        neighbour_index=np.zeros(0, np.int64),
        covis=CovisibilityTable.empty(4),
        provenance=provenance,
    )
    path = root / f"{name}.h5"
    save_scene(path, scene)
    return path, truth


def _run(root: Path, name: str, truth: dict[str, np.ndarray], shift: float) -> Path:
    records = []
    for frame, cam_from_world in truth.items():
        T = cam_from_world.copy()
        T[0, 3] -= shift  # the camera centre moves by +shift along x
        records.append(PoseRecord(frame, T, 100, 1.0))
    path = root / "run" / f"{name}.txt"
    write_pose_file(path, records)
    return path


def test_map_units_scene_has_no_metric_share(tmp_path):
    mapped, truth_m = _scene(tmp_path, "mapped", "arbitrary")
    metric, truth_t = _scene(tmp_path, "metric", None)
    _run(tmp_path, "mapped", truth_m, 0.02)  # 0.02 map units: "within 5cm" would say 100%
    _run(tmp_path, "metric", truth_t, 0.02)
    report = build_report(ReportConfig(runs=(tmp_path / "run",), scenes=(mapped, metric)))
    assert report.arbitrary_units == ("mapped",)
    text = render_report(report, "table")
    assert "— (0.02 u, 0.0°)" in text
    assert "100.0% (2cm, 0.0°)" in text  # the metric scene keeps its figure
    warnings = [ln for ln in text.splitlines() if ln.startswith("warning:")]
    assert len(warnings) == 1 and "mapped mapped without a scale" in warnings[0]
    rows = {r["scene"]: r for r in csv.DictReader(io.StringIO(render_report(report, "csv")))}
    assert (
        rows["mapped"]["pct_5cm_5deg"] == "nan"
        and abs(float(rows["mapped"]["median_t_map_units"]) - 0.02) < 1e-12
    )
    assert rows["metric"]["pct_5cm_5deg"] == "100.0" and rows["metric"]["median_t_map_units"] == ""
    assert rows["Complete"]["pct_5cm_5deg"] == "nan"  # pools map units with metres
    scenes = json.loads(render_report(report, "json"))["runs"][0]["scenes"]
    assert scenes[0]["units"] == "arbitrary" and "within_pct" not in scenes[0]
    assert scenes[1]["within_pct"]["5cm,5deg"] == 100.0
    html = accuracy_table(report)  # the HTML report's table says the same
    assert "— (0.02 u, 0.0°)" in html and "100.0% (2cm, 0.0°)" in html
    assert html.count("100.0%") == 1 and "mapped mapped without a scale" in html


def test_cli_prints_the_warning(tmp_path):
    mapped, truth = _scene(tmp_path, "mapped", "arbitrary")
    poses = _run(tmp_path, "mapped", truth, 0.5)
    result = CliRunner().invoke(app, ["report", str(poses), "--scene", str(mapped)])
    assert result.exit_code == 0, result.output
    assert "— (0.5 u, 0.0°)" in result.output
    assert "no 5cm/5° share is given" in result.output
