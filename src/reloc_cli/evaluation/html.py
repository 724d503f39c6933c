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

Views: "up" is minus the mean of the cameras' y axes (OpenCV y points down),
falling back to the direction in which the camera centres vary least; the first
horizontal axis is the main direction of the training camera centres, the
second completes a right-handed frame. Coordinates are metres from the mean
training camera centre.
"""

from __future__ import annotations

import base64
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from html import escape
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from reloc_cli import __version__
from reloc_cli.atomic import write_text_atomic
from reloc_cli.evaluation.curves import TrainingCurves
from reloc_cli.evaluation.errors import FrameError
from reloc_cli.evaluation.plots import X_RANGE_FACTOR, cumulative_share
from reloc_cli.evaluation.render import cell, failed_cell, in_map_units, map_units_cell, notes
from reloc_cli.evaluation.report import Report, RunReport
from reloc_cli.evaluation.run_settings import run_info, settings_rows
from reloc_cli.evaluation.runs import GroundTruth
from reloc_cli.evaluation.summary import Threshold
from reloc_cli.evaluation.svg import Chart, colour, error_colour
from reloc_cli.geometry import invert_rigid
from reloc_cli.progress import SILENT, ProgressSink

if TYPE_CHECKING:
    from reloc_cli.localization.localize import ModelLoader

WORST_FRAMES = 8
THUMB_WIDTH = 200
MAX_CLOUD_POINTS = 2500
CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'; script-src 'unsafe-inline'"

STATUS_OK, STATUS_FAILED, STATUS_NOT_LOCALIZED = "ok", "failed", "not localized"


# ---- per-frame facts ---------------------------------------------------------------------
def frame_status(e: FrameError, threshold: Threshold) -> str:
    """ok: within the threshold; failed: a pose outside it; not localized: no pose."""
    if e.failed:
        return STATUS_NOT_LOCALIZED
    if e.t_err_m < threshold.t_m and e.r_err_deg < threshold.r_deg:
        return STATUS_OK
    return STATUS_FAILED


def error_ratio(e: FrameError, threshold: Threshold) -> float:
    """max(t / t_threshold, r / r_threshold): 1 on the threshold, inf when not localized."""
    if e.failed:
        return math.inf
    return max(e.t_err_m / threshold.t_m, e.r_err_deg / threshold.r_deg)


def ratio_colour(ratio: float) -> str:
    """Green at 1/4 of the threshold or less, yellow on it, red at 4x or more."""
    if not math.isfinite(ratio):
        return error_colour(1.0)
    return error_colour((math.log2(max(ratio, 1e-9)) + 2.0) / 4.0)


def _valid_points(source_meta: Mapping[str, Any]) -> dict[str, int]:
    out = {}
    for f in source_meta.get("frames", []) or []:
        if isinstance(f, dict) and isinstance(f.get("valid_points"), int):
            out[str(f.get("name"))] = f["valid_points"]
    return out


# ---- figures -----------------------------------------------------------------------------
class _Ids:
    def __init__(self) -> None:
        self.n = 0

    def __call__(self, stem: str) -> str:
        self.n += 1
        return f"{stem}-{self.n}"


def cumulative_charts(report: Report, ids: _Ids) -> list[str]:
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


def view_basis(centres_N3: np.ndarray, cam_y_axes_N3: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(origin (3,), axes (3, 3) rows: horizontal 1, horizontal 2, up) from camera centres
    and the cameras' y axes in world coordinates (OpenCV: y points down); see module doc."""
    centres = np.asarray(centres_N3, float).reshape(-1, 3)
    origin = centres.mean(axis=0) if len(centres) else np.zeros(3)
    spread = centres - origin
    down = np.asarray(cam_y_axes_N3, float).reshape(-1, 3)
    up = -down.mean(axis=0) if len(down) else np.zeros(3)
    if np.linalg.norm(up) < 0.3:  # cameras roll too much for a mean "up"
        _, _, vt = np.linalg.svd(spread if len(spread) >= 3 else np.eye(3), full_matrices=True)
        up = vt[-1]
    up = up / np.linalg.norm(up)
    flat = spread - np.outer(spread @ up, up)
    if len(flat) >= 2 and np.linalg.norm(flat) > 1e-9:
        _, _, vt = np.linalg.svd(flat, full_matrices=False)
        h1 = vt[0] - (vt[0] @ up) * up
    else:
        h1 = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
    h1 = h1 / np.linalg.norm(h1)
    h2 = np.cross(up, h1)
    return origin, np.stack([h1, h2, up])


@dataclass(frozen=True)
class CloudPoints:
    xyz_N3: np.ndarray
    rgb_N3: np.ndarray
    frames: tuple[str, ...]


def _limits(values: np.ndarray, pad: float = 0.12) -> tuple[float, float]:
    v = values[np.isfinite(values)]
    if len(v) == 0:
        return (-1.0, 1.0)
    lo, hi = float(v.min()), float(v.max())
    span = max(hi - lo, 0.5)
    return lo - pad * span, hi + pad * span


def scene_views(
    gt: GroundTruth,
    run: RunReport,
    threshold: Threshold,
    ids: _Ids,
    cloud: CloudPoints | None = None,
) -> list[str]:
    """The top and side view of one scene for one run (two SVG elements)."""
    train = [f for f in gt.frames if getattr(f, "split", None) == "train"]
    train_c = np.array([np.asarray(f.world_from_cam)[:3, 3] for f in train]).reshape(-1, 3)
    ups = np.array([np.asarray(f.world_from_cam)[:3, 1] for f in train]).reshape(-1, 3)
    errors = [e for e in run.errors if e.scene == gt.scene]
    true_c = np.array([invert_rigid(gt.cam_from_world[e.name])[:3, 3] for e in errors]).reshape(
        -1, 3
    )
    if not len(train_c):  # a ground-truth pose file: frame the test cameras
        train_c_basis = true_c
        ups = np.array([invert_rigid(gt.cam_from_world[e.name])[:3, 1] for e in errors]).reshape(
            -1, 3
        )
    else:
        train_c_basis = train_c
    origin, axes = view_basis(train_c_basis, ups)

    def proj(p: np.ndarray) -> np.ndarray:
        return (np.asarray(p, float).reshape(-1, 3) - origin) @ axes.T

    est = np.full_like(true_c, np.nan)
    for i, e in enumerate(errors):
        rec = run.poses.get((gt.scene, e.name))
        if rec is not None and rec.cam_from_world is not None:
            est[i] = invert_rigid(rec.cam_from_world)[:3, 3]
    P_train, P_true, P_est = proj(train_c), proj(true_c), proj(est)
    frame_pts = np.concatenate([P_train, P_true])
    if cloud is not None and len(cloud.xyz_N3) >= 10:  # the scene, robustly: 2-98th percentiles
        C = proj(cloud.xyz_N3)
        frame_pts = np.concatenate([frame_pts, np.percentile(C, [2.0, 98.0], axis=0)])
    ratios = [error_ratio(e, threshold) for e in errors]
    colours = [ratio_colour(r) for r in ratios]
    tips = [
        f"{e.name}: not localized ({e.reason})"
        if e.failed
        else f"{e.name}: {100 * e.t_err_m:.1f} cm, {e.r_err_deg:.2f}°"
        for e in errors
    ]
    localized = np.array([not e.failed for e in errors], bool)
    out = []
    low = f"{100 * threshold.t_m / 4:g}cm,{threshold.r_deg / 4:g}°"
    high = f"{100 * threshold.t_m * 4:g}cm,{threshold.r_deg * 4:g}°"
    for key, (a, b), title, ylab in (
        ("top", (0, 1), "Top view", "across (m)"),
        ("side", (0, 2), "Side view", "up (m)"),
    ):
        chart = Chart(
            ids(f"view-{key}"),
            _limits(frame_pts[:, a]),
            _limits(frame_pts[:, b]),
            title=f"{title}: {gt.scene}, {run.label}",
            x_label="along the cameras' main direction (m)",
            y_label=ylab,
            width=470,
            height=380,
            equal_aspect=True,
        )
        if cloud is not None and len(cloud.xyz_N3):
            C = proj(cloud.xyz_N3)
            # far points first: the top view looks down (-up), the side view along +across
            order = np.argsort(-C[:, 1] if key == "side" else C[:, 2])
            hexes = ["#{:02x}{:02x}{:02x}".format(*map(int, c)) for c in cloud.rgb_N3[order]]
            chart.points(C[order, a], C[order, b], hexes, r=1.3, opacity=0.7, css_class="cloud")
        if len(P_train):
            chart.points(P_train[:, a], P_train[:, b], "#b0b0b0", r=1.8, label="training cameras")
        if localized.any():
            chart.segments(
                P_true[localized, a], P_true[localized, b], P_est[localized, a],
                P_est[localized, b], [c for c, ok in zip(colours, localized, strict=True) if ok],
            )  # fmt: skip
        chart.points(
            P_true[:, a], P_true[:, b], "none", r=3.2, stroke="#222", titles=tips,
            label="true centre", css_class="true",
        )  # fmt: skip
        if localized.any():
            sel = np.flatnonzero(localized)
            chart.points(
                P_est[sel, a], P_est[sel, b], [colours[i] for i in sel], r=2.4,
                titles=[tips[i] for i in sel], label="estimated centre", css_class="estimated",
            )  # fmt: skip
        if (~localized).any():
            sel = np.flatnonzero(~localized)
            chart.crosses(
                P_true[sel, a], P_true[sel, b], "#b2182b", titles=[tips[i] for i in sel],
                label="not localized",
            )  # fmt: skip
        chart.colour_bar(low, high)
        out.append(chart.render(f"view-{key}"))
    return out


def training_charts(curves: TrainingCurves, ids: _Ids) -> list[str]:
    out = []
    for panel in curves.panels:
        xs = np.concatenate([s.iterations for s in panel.series]).astype(float)
        ys = np.concatenate([s.values for s in panel.series])
        ys = ys[np.isfinite(ys)]
        if panel.log_y:
            ys = ys[ys > 0]
            y_range = (float(ys.min()) / 1.3, float(ys.max()) * 1.3) if len(ys) else (1e-3, 1.0)
        else:
            y_range = _limits(ys, 0.05)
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
    ids = _Ids()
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


def cloud_points(frames, max_points: int = MAX_CLOUD_POINTS, seed: int = 0) -> CloudPoints:
    """The inliers of FramePoints (``export.points``), subsampled to ``max_points``."""
    from reloc_cli.export.points import stack_points

    xyz, rgb = stack_points(frames, inliers_only=True)
    if len(xyz) > max_points:
        keep = np.sort(np.random.default_rng(seed).choice(len(xyz), max_points, replace=False))
        xyz, rgb = xyz[keep], rgb[keep]
    return CloudPoints(xyz, rgb, tuple(f.name for f in frames))


def write_html(report: Report, path: Path, **kwargs: Any) -> Path:
    """Write render_html's page atomically."""
    path = Path(path)
    write_text_atomic(path, render_html(report, **kwargs))
    return path


def _model_scene_name(model: Path) -> str | None:
    from reloc_cli.errors import CheckpointError
    from reloc_cli.training.checkpoint import read_checkpoint
    from reloc_cli.training.run_folder import RunFolder

    try:
        return str(RunFolder.of(model).stored().meta["scene_name"])
    except (CheckpointError, KeyError):
        return str(read_checkpoint(model)["meta"]["scene_name"])


def model_cloud(
    report: Report,
    model: Path,
    frames: int = 4,
    device: str = "auto",
    progress: ProgressSink = SILENT,
    model_loader: ModelLoader | None = None,
) -> dict[str, CloudPoints]:
    """The point cloud of ``model`` for the scene it was trained on: the final poses'
    inliers of ``frames`` test frames spread over the split, with the solver settings
    of the first run's side file (so the inliers are those of its poses).
    progress: ``predict_scene_points``' task ``predict``.
    model_loader: reads ``model`` (None: ``localize``'s default)."""
    from reloc_cli.errors import ConfigError, RelocError
    from reloc_cli.export.points import predict_scene_points
    from reloc_cli.solver.base import SolverOptions

    scenes = [gt for gt in report.ground_truth if gt.frames and gt.split is not None]
    if not scenes:
        raise ConfigError("--model needs a scene file (--scene) to take test images from")
    gt = scenes[0]
    if len(scenes) > 1:
        name = _model_scene_name(Path(model))
        match = [g for g in scenes if g.scene == name]
        if not match:
            raise ConfigError(
                f"--model was trained on scene {name!r}, which is not among the scenes "
                f"{', '.join(g.scene for g in scenes)}"
            )
        gt = match[0]
    names = list(gt.cam_from_world)
    picks = sorted(
        {round(float(x)) for x in np.linspace(0, len(names) - 1, min(frames, len(names)))}
    )
    side: Mapping[str, Any] = {}
    for run in report.runs:
        src = run.scene_sources.get(gt.scene)
        if src is not None and src.meta:
            side = src.meta
            break
    recorded = dict(side.get("solver_options") or {})
    if recorded and "adaptive_refine" not in recorded:
        recorded["adaptive_refine"] = False  # localized before the option existed
    try:
        options = SolverOptions(**recorded)
    except (TypeError, RelocError):
        options = SolverOptions()
    predicted = predict_scene_points(
        Path(model),
        gt.source,
        gt.split or "test",
        frames=[names[i] for i in picks],
        device=device,
        solver=str(side.get("solver") or "ours"),
        solver_options=options,
        seed=int(side.get("seed") or 0),
        progress=progress,
        model_loader=model_loader,
    )
    return {gt.scene: cloud_points(predicted)}
