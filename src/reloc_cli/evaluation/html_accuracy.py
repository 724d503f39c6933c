"""The HTML report's accuracy panels: the 5cm/5° table (the cells of ``render.cell``,
one column per run) and the cumulative translation and rotation error curves, one
line per run (docs/report.md, items 1 and 2)."""

from __future__ import annotations

from html import escape

import numpy as np

from reloc_cli.evaluation.errors import NOT_LOCALIZED
from reloc_cli.evaluation.html_table import td
from reloc_cli.evaluation.plots import X_RANGE_FACTOR, cumulative_share
from reloc_cli.evaluation.render import cell, failed_cell, in_map_units, map_units_cell, notes
from reloc_cli.evaluation.report import Report
from reloc_cli.evaluation.svg import Chart, FigureIds, colour


def accuracy_table(report: Report) -> str:
    th = ["<th>Scene</th>"]
    for run in report.runs:
        th.append(f"<th>{escape(run.label)}</th>")
        th += [f"<th>{escape(run.label)} {escape(t.display)}</th>" for t in report.thresholds[1:]]
        th.append(f"<th>{escape(run.label)} {NOT_LOCALIZED}</th>")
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
                tds.append(td(map_units_cell(stats), cls="cell"))
                tds += [td("—") for _ in report.thresholds[1:]]
            else:
                tds.append(td(cell(stats), cls="cell", extra=extra))
                tds += [td(f"{stats.within_pct(j):.1f}%") for j in range(1, len(report.thresholds))]
            tds.append(td(f"{failed_cell(stats)} / {stats.frames}"))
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


def curves_panel(report: Report, ids: FigureIds) -> str:
    """The error curves with the note on how to read them."""
    return (
        '<p class="note">Share of all frames (scenes pooled) with an error at or below x; '
        "frames not localized never reach the curve. Dashed: the thresholds.</p>"
        f'<div class="figs">{"".join(cumulative_charts(report, ids))}</div>'
    )
