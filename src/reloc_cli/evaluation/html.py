"""`reloc report --html`: one self-contained HTML page of a Report.

Everything is inline: figures are SVG drawn by ``evaluation.svg``, thumbnails
are base64 JPEG, the only script (sorting the frame tables) and the styles are
in the page, and a Content-Security-Policy forbids every network request. The
page holds, in order (docs/report.md explains how to read each):

1. the 5cm/5° table (the cells of ``render.cell``, one column per run);
2. cumulative translation and rotation error curves, one line per run;
3. per scene and run, a top and a side view of the camera centres: training
   cameras grey, true test centres hollow, estimated ones filled and joined to
   the true ones by lines coloured by error, not-localized frames as crosses, and
   optionally (``points``) the predicted scene coordinates of a few test frames;
4. per run, thumbnails of the worst frames and a sortable per-frame table;
5. per run, the settings and training curves read from its run folder.

Each frame's status and colour, and the views of item 3 (their axes):
``evaluation.html_views``.
"""

from __future__ import annotations

import base64
import math
from collections.abc import Mapping, Sequence
from html import escape
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from reloc_cli import __version__
from reloc_cli.atomic import write_text_atomic
from reloc_cli.evaluation.curves import TrainingCurves
from reloc_cli.evaluation.html_views import (
    STATUS_FAILED,
    STATUS_NOT_LOCALIZED,
    STATUS_OK,
    CloudPoints,
    FigureIds,
    axis_limits,
    error_ratio,
    frame_status,
    scene_views,
)
from reloc_cli.evaluation.plots import X_RANGE_FACTOR, cumulative_share
from reloc_cli.evaluation.render import cell, failed_cell, in_map_units, map_units_cell, notes
from reloc_cli.evaluation.report import Report, RunReport
from reloc_cli.evaluation.run_settings import run_info, settings_rows
from reloc_cli.evaluation.runs import GroundTruth
from reloc_cli.evaluation.summary import Threshold
from reloc_cli.evaluation.svg import Chart, colour

WORST_FRAMES = 8
THUMB_WIDTH = 200
CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'; script-src 'unsafe-inline'"


def _valid_points(source_meta: Mapping[str, Any]) -> dict[str, int]:
    out = {}
    for f in source_meta.get("frames", []) or []:
        if isinstance(f, dict) and isinstance(f.get("valid_points"), int):
            out[str(f.get("name"))] = f["valid_points"]
    return out


# ---- figures -----------------------------------------------------------------------------
def cumulative_charts(report: Report, ids: FigureIds) -> list[str]:
    t_max = X_RANGE_FACTOR * 100.0 * max(t.t_m for t in report.thresholds)
    r_max = X_RANGE_FACTOR * max(t.r_deg for t in report.thresholds)
    out = []
    for key, label, unit, xmax, scale, get, thr in (
        ("translation", "Position error", "cm", t_max, 100.0, lambda e: e.t_err_m, "t_m"),
        ("rotation", "Rotation error", "°", r_max, 1.0, lambda e: e.r_err_deg, "r_deg"),
    ):
        chart = Chart(
            ids(f"cum-{key}"),
            (0.0, xmax),
            (0.0, 100.0),
            title=f"{label}: cumulative share of frames",
            x_label=f"{label.lower()} ({unit})",
            y_label="frames at or below (%)",
        )
        for t in report.thresholds:
            chart.vline(scale * getattr(t, thr))
        grid = np.linspace(0.0, xmax, 400)
        for i, run in enumerate(report.runs):
            values = np.array([scale * get(e) for e in run.errors])
            chart.line(grid, cumulative_share(values, grid), colour(i), label=run.label)
        out.append(chart.render(f"cumulative-{key}"))
    return out


def training_charts(curves: TrainingCurves, ids: FigureIds) -> list[str]:
    out = []
    for panel in curves.panels:
        xs = np.concatenate([s.iterations for s in panel.series]).astype(float)
        ys = np.concatenate([s.values for s in panel.series])
        ys = ys[np.isfinite(ys)]
        if panel.log_y:
            ys = ys[ys > 0]
            y_range = (float(ys.min()) / 1.3, float(ys.max()) * 1.3) if len(ys) else (1e-3, 1.0)
        else:
            y_range = axis_limits(ys, 0.05)
        chart = Chart(
            ids(f"train-{panel.key}"),
            (float(xs.min()) if len(xs) else 0.0, float(xs.max()) if len(xs) else 1.0),
            y_range,
            title=panel.title,
            x_label="iteration",
            y_label=panel.y_label,
            log_y=panel.log_y,
            width=460,
            height=260,
        )
        for it, _stage in curves.stage_changes:
            chart.vline(it)
        for i, s in enumerate(panel.series):
            chart.line(s.iterations, s.values, colour(i), width=1.2,
                       label=s.name if len(panel.series) > 1 else None)  # fmt: skip
        out.append(chart.render(f"training-{panel.key}"))
    return out


# ---- page parts --------------------------------------------------------------------------
def _td(text: str, sort: float | str | None = None, cls: str = "", extra: str = "") -> str:
    attrs = f' class="{cls}"' if cls else ""
    if sort is not None:
        value = (
            sort
            if isinstance(sort, str)
            else ("Infinity" if math.isinf(sort) else repr(float(sort)))
        )
        attrs += f' data-sort="{escape(str(value))}"'
    return f"<td{attrs}{extra}>{escape(text)}</td>"


def accuracy_table(report: Report) -> str:
    th = ["<th>Scene</th>"]
    for run in report.runs:
        th.append(f"<th>{escape(run.label)}</th>")
        th += [f"<th>{escape(run.label)} {escape(t.display)}</th>" for t in report.thresholds[1:]]
        th.append(f"<th>{escape(run.label)} failed</th>")
    rows = []
    for scene in [*report.scenes, None]:
        name = scene if scene is not None else "Complete"
        tds = [f"<th scope=row>{escape(name)}</th>"]
        for run in report.runs:
            stats = run.summary.scene(scene) if scene is not None else run.summary.complete
            main = report.thresholds[0]
            extra = (
                f' data-run="{escape(run.label)}" data-scene="{escape(name)}" '
                f'data-threshold="{escape(main.label)}" data-pct="{stats.within_pct(0)!r}"'
            )
            if in_map_units(report, scene):  # `reloc map` without a scale: no metric share
                tds.append(_td(map_units_cell(stats), cls="cell"))
                tds += [_td("—") for _ in report.thresholds[1:]]
            else:
                tds.append(_td(cell(stats), cls="cell", extra=extra))
                tds += [
                    _td(f"{stats.within_pct(j):.1f}%") for j in range(1, len(report.thresholds))
                ]
            tds.append(_td(f"{failed_cell(stats)} / {stats.frames}"))
        cls = ' class="complete"' if scene is None else ""
        rows.append(f"<tr{cls}>{''.join(tds)}</tr>")
    split = f", {report.split} split" if report.split else ""
    caption = f"{report.thresholds[0].display} (median error){split}"
    out = (
        f'<table class="accuracy" id="accuracy"><caption>{escape(caption)}</caption>'
        f"<thead><tr>{''.join(th)}</tr></thead><tbody>{''.join(rows)}</tbody></table>"
    )
    lines = notes(report)
    if lines:
        out += '<ul class="notes">' + "".join(f"<li>{escape(n)}</li>" for n in lines) + "</ul>"
    return out


def _thumbnail(path: Path | None) -> str | None:
    if path is None or not Path(path).is_file():
        return None
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        return None
    h, w = image.shape[:2]
    size = (THUMB_WIDTH, max(1, round(h * THUMB_WIDTH / w)))
    small = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, 80])
    return base64.b64encode(buf.tobytes()).decode("ascii") if ok else None


def _frame_facts(run: RunReport, gts: Sequence[GroundTruth], threshold: Threshold) -> list[dict]:
    images = {(gt.scene, f.name): getattr(f, "image_path", None) for gt in gts for f in gt.frames}
    valid: dict[tuple[str, str], int] = {}
    for scene, src in run.scene_sources.items():
        valid.update({(scene, n): v for n, v in _valid_points(src.meta).items()})
    facts = []
    for e in run.errors:
        rec = run.poses.get((e.scene, e.name))
        inliers = rec.inliers if rec is not None else None
        v = valid.get((e.scene, e.name))
        ratio = inliers / v if inliers is not None and v else None
        facts.append(
            {
                "error": e,
                "status": frame_status(e, threshold),
                "ratio": error_ratio(e, threshold),
                "inliers": inliers,
                "inlier_ratio": ratio,
                "image": images.get((e.scene, e.name)),
            }
        )
    return facts


def _status_text(fact: dict) -> str:
    e = fact["error"]
    if fact["status"] == STATUS_NOT_LOCALIZED:
        return f"not localized ({e.reason})" if e.reason else "not localized"
    return fact["status"]


def worst_frames(facts: list[dict], count: int) -> str:
    worst = sorted(facts, key=lambda f: -f["ratio"])[:count]
    cards = []
    for f in worst:
        e = f["error"]
        b64 = _thumbnail(Path(f["image"])) if f["image"] is not None else None
        img = (
            f'<img alt="{escape(e.name)}" src="data:image/jpeg;base64,{b64}">'
            if b64
            else '<div class="noimage">no image</div>'
        )
        err = "" if e.failed else f"{100 * e.t_err_m:.1f} cm, {e.r_err_deg:.2f}°"
        cards.append(
            f'<figure class="thumb {f["status"].replace(" ", "-")}">{img}<figcaption>'
            f"<b>{escape(e.name)}</b><br>{escape(_status_text(f))} {escape(err)}</figcaption></figure>"
        )
    return f'<div class="thumbs">{"".join(cards)}</div>'


def frame_table(facts: list[dict], label: str) -> str:
    head = (
        "<thead><tr><th>Scene</th><th>Frame</th>"
        '<th data-type="number" aria-sort="descending">Position error (cm)</th>'
        '<th data-type="number">Rotation error (°)</th><th data-type="number">Inliers</th>'
        '<th data-type="number">Inlier ratio</th><th>Status</th></tr></thead>'
    )
    rows = []
    for f in sorted(facts, key=lambda f: -f["error"].t_err_m):
        e = f["error"]
        t = "–" if e.failed else f"{100 * e.t_err_m:.1f}"
        r = "–" if e.failed else f"{e.r_err_deg:.2f}"
        inl = f["inliers"]
        ratio = f["inlier_ratio"]
        cls = f["status"].replace(" ", "-")
        rows.append(
            f'<tr class="{cls}">'
            + _td(e.scene, e.scene)
            + _td(e.name, e.name)
            + _td(t, 100 * e.t_err_m)
            + _td(r, e.r_err_deg)
            + _td("–" if inl is None else str(inl), -1 if inl is None else inl)
            + _td("–" if ratio is None else f"{100 * ratio:.0f}%", -1 if ratio is None else ratio)
            + _td(_status_text(f), f["status"])
            + "</tr>"
        )
    return (
        f'<table class="frames sortable" data-run="{escape(label)}">{head}'
        f"<tbody>{''.join(rows)}</tbody></table>"
    )


SCRIPT = """
(function () {
  function key(cell, numeric) {
    var v = cell.getAttribute("data-sort");
    if (v === null) { v = cell.textContent; }
    if (!numeric) { return v; }
    var x = parseFloat(v);
    return isNaN(x) ? Infinity : x;
  }
  var tables = document.querySelectorAll("table.sortable");
  Array.prototype.forEach.call(tables, function (table) {
    var heads = table.tHead.rows[0].cells;
    Array.prototype.forEach.call(heads, function (th, col) {
      th.addEventListener("click", function () {
        var numeric = th.getAttribute("data-type") === "number";
        var dir = th.getAttribute("aria-sort") === "ascending" ? -1 : 1;
        Array.prototype.forEach.call(heads, function (h) { h.removeAttribute("aria-sort"); });
        th.setAttribute("aria-sort", dir === 1 ? "ascending" : "descending");
        var body = table.tBodies[0];
        var rows = Array.prototype.slice.call(body.rows);
        rows.sort(function (a, b) {
          var x = key(a.cells[col], numeric), y = key(b.cells[col], numeric);
          return (x < y ? -1 : x > y ? 1 : 0) * dir;
        });
        rows.forEach(function (r) { body.appendChild(r); });
      });
    });
  });
})();
"""

STYLE = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 0 auto;
  max-width: 1000px; padding: 12px 20px 40px; color: #222; }
h1 { margin-bottom: 0; } h2 { border-bottom: 1px solid #ddd; padding-bottom: 3px; margin-top: 28px; }
.meta { color: #666; margin-top: 4px; }
nav a { margin-right: 12px; }
table { border-collapse: collapse; margin: 8px 0; font-size: 13px; }
th, td { border: 1px solid #ddd; padding: 3px 8px; text-align: right; }
th:first-child, td:first-child { text-align: left; }
caption { text-align: left; font-weight: bold; padding: 4px 0; }
tr.complete { background: #f3f3f3; font-weight: bold; }
table.settings td, table.settings th { text-align: left; vertical-align: top; }
table.frames th { cursor: pointer; background: #fafafa; position: sticky; top: 0; }
table.frames th[aria-sort=ascending]::after { content: " ▲"; }
table.frames th[aria-sort=descending]::after { content: " ▼"; }
table.frames td:nth-child(2) { text-align: left; }
table.frames td:last-child, table.frames th:last-child { text-align: left; }
tr.failed td:last-child { color: #b35806; } tr.not-localized td:last-child { color: #b2182b; }
.figs { display: flex; flex-wrap: wrap; gap: 10px; }
.figs svg { max-width: 100%; height: auto; }
.thumbs { display: flex; flex-wrap: wrap; gap: 10px; }
figure.thumb { margin: 0; width: 200px; font-size: 12px; }
figure.thumb img { width: 200px; display: block; border: 3px solid #ccc; }
figure.thumb.failed img { border-color: #f1a340; } figure.thumb.not-localized img { border-color: #d6604d; }
.noimage { width: 194px; height: 100px; border: 3px dashed #ccc; color: #999; display: flex;
  align-items: center; justify-content: center; }
.tablewrap { max-height: 480px; overflow: auto; display: inline-block; }
details { margin: 8px 0; } summary { cursor: pointer; font-weight: bold; }
.note { color: #666; }
"""


def render_html(
    report: Report,
    points: Mapping[str, CloudPoints] | None = None,
    worst: int = WORST_FRAMES,
    title: str = "reloc report",
) -> str:
    """The whole page as a string (see the module docstring)."""
    ids = FigureIds()
    threshold = report.thresholds[0]
    parts = []
    split = f"{report.split} split, " if report.split else ""
    runs_text = ", ".join(r.label for r in report.runs)
    parts.append(
        f"<h1>{escape(title)}</h1>"
        f'<p class="meta">{escape(split)}{len(report.scenes)} scene(s): '
        f"{escape(', '.join(report.scenes))}; {len(report.runs)} run(s): {escape(runs_text)}; "
        f"written by reloc {escape(__version__)}</p>"
        '<nav><a href="#accuracy-section">Accuracy</a><a href="#curves">Error curves</a>'
        '<a href="#views">Scene views</a><a href="#frames">Frames</a>'
        '<a href="#settings">Settings and training</a></nav>'
    )
    parts.append('<h2 id="accuracy-section">Accuracy</h2>' + accuracy_table(report))
    parts.append(
        '<h2 id="curves">Cumulative error curves</h2>'
        '<p class="note">Share of all frames (scenes pooled) with an error at or below x; '
        "frames not localized never reach the curve. Dashed: the thresholds.</p>"
        f'<div class="figs">{"".join(cumulative_charts(report, ids))}</div>'
    )
    view_parts = []
    for gt in report.ground_truth:
        cloud = (points or {}).get(gt.scene)
        for i, run in enumerate(report.runs):
            figs = "".join(scene_views(gt, run, threshold, ids, cloud))
            open_attr = " open" if i == 0 else ""
            cloud_note = (
                f" Point cloud: the final poses' inliers of {len(cloud.frames)} test frames "
                f"({len(cloud.xyz_N3)} points shown)."
                if cloud is not None
                else ""
            )
            view_parts.append(
                f"<details{open_attr}><summary>{escape(gt.scene)}: {escape(run.label)}</summary>"
                f'<p class="note">Grey: training cameras. Hollow: true centres of the '
                f"{escape(gt.split or 'test')} frames; filled: estimated centres, joined to the "
                "true ones by lines coloured by error (green: a quarter of the threshold, yellow: "
                f"on it, red: 4x it); crosses: not localized.{escape(cloud_note)}</p>"
                f'<div class="figs">{figs}</div></details>'
            )
    parts.append('<h2 id="views">Scene views</h2>' + "".join(view_parts))
    frame_parts = []
    for i, run in enumerate(report.runs):
        facts = _frame_facts(run, report.ground_truth, threshold)
        open_attr = " open" if i == 0 else ""
        counts = {s: sum(f["status"] == s for f in facts) for s in (STATUS_OK, STATUS_FAILED, STATUS_NOT_LOCALIZED)}  # fmt: skip
        frame_parts.append(
            f"<details{open_attr}><summary>{escape(run.label)}: {counts[STATUS_OK]} ok, "
            f"{counts[STATUS_FAILED]} failed, {counts[STATUS_NOT_LOCALIZED]} not localized"
            f"</summary><h3>Worst {min(worst, len(facts))} frames</h3>"
            f"{worst_frames(facts, worst)}<h3>All frames</h3>"
            '<p class="note">Click a column to sort. ok: within '
            f"{escape(threshold.display)}; failed: a pose outside it; not localized: no pose. "
            "Inlier ratio: inliers of the final pose over the network's finite predictions.</p>"
            f'<div class="tablewrap">{frame_table(facts, run.label)}</div></details>'
        )
    parts.append('<h2 id="frames">Frames</h2>' + "".join(frame_parts))
    settings_parts = []
    for run in report.runs:
        info = run_info(run)
        rows = "".join(
            f"<tr><th>{escape(k)}</th><td>{escape(v)}</td></tr>" for k, v in settings_rows(info)
        )
        note = f'<p class="note">{escape(info.note)}</p>' if info.note else ""
        curves = ""
        if info.curves is not None and info.curves.panels:
            curves = f'<div class="figs">{"".join(training_charts(info.curves, ids))}</div>'
        elif info.folder is not None:
            curves = '<p class="note">no training metrics logged in the run folder</p>'
        settings_parts.append(
            f'<h3>{escape(run.label)}</h3>{note}<table class="settings">{rows}</table>{curves}'
        )
    parts.append('<h2 id="settings">Settings and training</h2>' + "".join(settings_parts))
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f'<meta http-equiv="Content-Security-Policy" content="{CSP}">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{escape(title)}</title><style>{STYLE}</style></head><body>"
        + "".join(parts)
        + f"<script>{SCRIPT}</script></body></html>\n"
    )


def write_html(report: Report, path: Path, **kwargs: Any) -> Path:
    """Write render_html's page atomically."""
    path = Path(path)
    write_text_atomic(path, render_html(report, **kwargs))
    return path
