"""Render a Report as markdown, csv or json (the terminal table is the CLI's:
``reloc_cli.cli.report_table``, from the same cells).

Table and markdown cells follow the paper's Table 1: ``95.1% (2cm, 0.6°)`` is
the share of frames within 5cm/5° with the median translation error (whole
centimetres, one decimal under 1 cm; metres from 10 m on, e.g. 155.6m, so a
run far off reads as one) and median rotation error (one decimal); the last
column counts the frames not localized.
csv and json carry the unrounded numbers (``failed``: the frames not localized); an
infinite median (half the frames or more not localized) is ``inf`` in csv and ``null`` in json.

A scene in arbitrary map units (``Report.arbitrary_units``: mapped without a
scale) shows ``— (0.021 u, 0.8°)``: the median errors in map units and degrees,
no share within a metric threshold; a one-line warning says so. csv and json
then give ``median_t_map_units`` and no metric figures for it.
"""

from __future__ import annotations

import csv
import io
import json
import math
from typing import Any

from reloc_cli.errors import ConfigError
from reloc_cli.evaluation.errors import NOT_LOCALIZED
from reloc_cli.evaluation.report import Report
from reloc_cli.evaluation.summary import SceneStats

TEXT_FORMATS = ("markdown", "csv", "json")


def format_cm(t_m: float) -> str:
    if math.isinf(t_m):
        return "inf"
    cm = 100.0 * t_m
    if t_m >= 10.0:
        return f"{t_m:.1f}m"
    return f"{cm:.1f}cm" if cm < 1.0 else f"{cm:.0f}cm"


def format_deg(r_deg: float) -> str:
    return "inf" if math.isinf(r_deg) else f"{r_deg:.1f}°"


def cell(stats: SceneStats) -> str:
    """``95.1% (2cm, 0.6°)``: within the first threshold, with the medians."""
    return f"{stats.within_pct(0):.1f}% ({format_cm(stats.median_t_m)}, {format_deg(stats.median_r_deg)})"


def format_units(t: float) -> str:
    return "inf" if math.isinf(t) else f"{t:.3g} u"


def map_units_cell(stats: SceneStats) -> str:
    """``— (0.021 u, 0.8°)``: medians in map units, no metric threshold share."""
    return f"— ({format_units(stats.median_t_m)}, {format_deg(stats.median_r_deg)})"


def in_map_units(report: Report, scene: str | None) -> bool:
    """Whether a row (a scene, or None for Complete) is in arbitrary map units."""
    if scene is None:
        return bool(report.arbitrary_units)
    return scene in report.arbitrary_units


def units_warning(report: Report) -> str | None:
    if not report.arbitrary_units:
        return None
    return (
        f"warning: {', '.join(report.arbitrary_units)} mapped without a scale (`reloc map` "
        "without --scale, --known-distance or --align-to): translation errors are in map "
        "units (u), and no 5cm/5° share is given"
    )


def failed_cell(stats: SceneStats) -> str:
    """``2 (1 missing)``: the frames not localized, those the run does not list among them."""
    return f"{stats.failed} ({stats.missing} missing)" if stats.missing else str(stats.failed)


def table_cells(report: Report) -> tuple[list[str], list[list[str]]]:
    """Header and rows shared by the terminal table and markdown (Complete last)."""
    header = ["Scene"]
    for run in report.runs:
        header.append(run.label)
        header += [f"{run.label} {t.display}" for t in report.thresholds[1:]]
        header.append(f"{run.label} {NOT_LOCALIZED}")
    rows = []
    for scene in [*report.scenes, None]:
        row = [scene if scene is not None else "Complete"]
        units = in_map_units(report, scene)
        for run in report.runs:
            stats = run.summary.scene(scene) if scene is not None else run.summary.complete
            row.append(map_units_cell(stats) if units else cell(stats))
            row += [
                "—" if units else f"{stats.within_pct(j):.1f}%"
                for j in range(1, len(report.thresholds))
            ]
            row.append(f"{failed_cell(stats)} / {stats.frames}")
        rows.append(row)
    return header, rows


def table_title(report: Report) -> str:
    split = f", {report.split} split" if report.split else ""
    return f"{report.thresholds[0].display} (median error){split}"


def notes(report: Report) -> list[str]:
    """The units warning (if any), then one line per note of each run, labelled."""
    warning = units_warning(report)
    lines = [warning] if warning else []
    return lines + [f"{run.label}: {note}" for run in report.runs for note in run.notes]


def _markdown(report: Report) -> str:
    header, rows = table_cells(report)

    def line(cells: list[str]) -> str:
        return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"

    out = [
        f"**{table_title(report)}**",
        "",
        line(header),
        "|" + "|".join([":---"] + ["---:"] * (len(header) - 1)) + "|",
    ]
    out += [line(r) for r in rows]
    lines = notes(report)
    if lines:
        out += ["", *[f"- {n}" for n in lines]]
    return "\n".join(out) + "\n"


def _pct_key(label: str) -> str:
    return "pct_" + label.replace(",", "_").replace(".", "p")


def _csv(report: Report) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    extra = ["median_t_map_units"] if report.arbitrary_units else []
    writer.writerow(
        ["run", "scene", "frames", "failed", "missing", "median_t_cm", "median_r_deg"]
        + [_pct_key(t.label) for t in report.thresholds]
        + extra
    )
    nan = repr(math.nan)
    for run in report.runs:
        for stats in [*run.summary.scenes, run.summary.complete]:
            units = in_map_units(report, None if stats is run.summary.complete else stats.scene)
            writer.writerow(
                [run.label, stats.scene, stats.frames, stats.failed, stats.missing]
                + [nan if units else repr(100.0 * stats.median_t_m), repr(stats.median_r_deg)]
                + [
                    nan if units else repr(stats.within_pct(j))
                    for j in range(len(report.thresholds))
                ]
                + ([repr(stats.median_t_m) if units else ""] if extra else [])
            )
    return buf.getvalue()


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


def _stats_json(stats: SceneStats, report: Report, scene: str | None = None) -> dict[str, Any]:
    if in_map_units(report, scene):
        return {
            "scene": stats.scene,
            "frames": stats.frames,
            "failed": stats.failed,
            "missing": stats.missing,
            "units": "arbitrary",
            "median_t_map_units": _finite_or_none(stats.median_t_m),
            "median_r_deg": _finite_or_none(stats.median_r_deg),
        }
    return {
        "scene": stats.scene,
        "frames": stats.frames,
        "failed": stats.failed,
        "missing": stats.missing,
        "median_t_cm": _finite_or_none(100.0 * stats.median_t_m),
        "median_r_deg": _finite_or_none(stats.median_r_deg),
        "within": {t.label: stats.within[j] for j, t in enumerate(report.thresholds)},
        "within_pct": {t.label: stats.within_pct(j) for j, t in enumerate(report.thresholds)},
    }


def _run_settings_json(run) -> list[dict[str, Any]]:
    """What produced each of the run's pose files, from its side file: the method, the
    solver's settings and the training's (recipe, precision, every active loss term
    with its weight and steps, the triangulated warm start included)."""
    settings = []
    for scene, source in sorted(run.scene_sources.items()):
        meta = source.meta or {}
        settings.append(
            {
                "scene": scene,
                "pose_file": str(source.path),
                "method": meta.get("method"),
                "solver_options": meta.get("solver_options"),
                "training": meta.get("training"),
            }
        )
    return settings


def report_json(report: Report) -> dict[str, Any]:
    return {
        "split": report.split,
        "thresholds": [
            {"label": t.label, "t_m": t.t_m, "r_deg": t.r_deg} for t in report.thresholds
        ],
        "scenes": list(report.scenes),
        "runs": [
            {
                "label": run.label,
                "sources": [str(p) for p in run.sources],
                "scenes": [_stats_json(s, report, s.scene) for s in run.summary.scenes],
                "complete": _stats_json(run.summary.complete, report),
                "notes": list(run.notes),
                "settings": _run_settings_json(run),
            }
            for run in report.runs
        ],
    }


def render_text(report: Report, fmt: str) -> str:
    """The report as text in one of TEXT_FORMATS; another format is a ConfigError."""
    if fmt == "markdown":
        return _markdown(report)
    if fmt == "csv":
        return _csv(report)
    if fmt == "json":
        return json.dumps(report_json(report), indent=2, allow_nan=False) + "\n"
    raise ConfigError(f"unknown format {fmt!r}: choose one of {', '.join(TEXT_FORMATS)}")
