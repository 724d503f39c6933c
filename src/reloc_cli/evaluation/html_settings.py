"""The HTML report's settings and training panel: per run, the settings read from
its run folder (``run_settings``) and its training curves (``curves``) as SVG."""

from __future__ import annotations

from html import escape

import numpy as np

from reloc_cli.evaluation.curves import TrainingCurves
from reloc_cli.evaluation.report import Report
from reloc_cli.evaluation.run_settings import run_info, settings_rows
from reloc_cli.evaluation.svg import Chart, FigureIds, axis_limits, colour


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


def settings_panel(report: Report, ids: FigureIds) -> str:
    """Per run: its settings table, then its training curves (or why there are none)."""
    parts = []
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
        parts.append(
            f'<h3>{escape(run.label)}</h3>{note}<table class="settings">{rows}</table>{curves}'
        )
    return "".join(parts)
