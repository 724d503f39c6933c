"""`reloc report --html`: one self-contained HTML page of a Report.

Everything is inline: figures are SVG drawn by ``evaluation.svg``, thumbnails
are base64 JPEG, the only script (sorting the frame tables) and the styles are
in the page, and a Content-Security-Policy forbids every network request. The
page holds, in order (docs/report.md explains how to read each), one panel a module:

1. the 5cm/5° table (the cells of ``render.cell``, one column per run);
2. cumulative translation and rotation error curves, one line per run
   (both ``evaluation.html_accuracy``);
3. per scene and run, a top and a side view of the camera centres: training
   cameras grey, true test centres hollow, estimated ones filled and joined to
   the true ones by lines coloured by error, not-localized frames as crosses, and
   optionally (``points``) the predicted scene coordinates of a few test frames
   (``evaluation.html_views``);
4. per run, thumbnails of the worst frames and a sortable per-frame table
   (``evaluation.html_frames``; each frame's status and colour: ``evaluation.html_status``);
5. per run, the settings and training curves read from its run folder
   (``evaluation.html_settings``).

This module is the page around them: its head, styles, title, navigation and headings.
"""

from __future__ import annotations

from collections.abc import Mapping
from html import escape
from pathlib import Path
from typing import Any

from reloc_cli import __version__
from reloc_cli.atomic import write_text_atomic
from reloc_cli.evaluation.html_accuracy import accuracy_table, curves_panel
from reloc_cli.evaluation.html_frames import WORST_FRAMES, frames_panel
from reloc_cli.evaluation.html_settings import settings_panel
from reloc_cli.evaluation.html_table import SCRIPT
from reloc_cli.evaluation.html_views import CloudPoints, views_panel
from reloc_cli.evaluation.report import Report
from reloc_cli.evaluation.svg import FigureIds

CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'; script-src 'unsafe-inline'"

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
tr.outside td:last-child { color: #b35806; } tr.not-localized td:last-child { color: #b2182b; }
.figs { display: flex; flex-wrap: wrap; gap: 10px; }
.figs svg { max-width: 100%; height: auto; }
.thumbs { display: flex; flex-wrap: wrap; gap: 10px; }
figure.thumb { margin: 0; width: 200px; font-size: 12px; }
figure.thumb img { width: 200px; display: block; border: 3px solid #ccc; }
figure.thumb.outside img { border-color: #f1a340; } figure.thumb.not-localized img { border-color: #d6604d; }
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
    split = f"{report.split} split, " if report.split else ""
    runs_text = ", ".join(r.label for r in report.runs)
    parts = [
        f"<h1>{escape(title)}</h1>"
        f'<p class="meta">{escape(split)}{len(report.scenes)} scene(s): '
        f"{escape(', '.join(report.scenes))}; {len(report.runs)} run(s): {escape(runs_text)}; "
        f"written by reloc {escape(__version__)}</p>"
        '<nav><a href="#accuracy-section">Accuracy</a><a href="#curves">Error curves</a>'
        '<a href="#views">Scene views</a><a href="#frames">Frames</a>'
        '<a href="#settings">Settings and training</a></nav>',
        '<h2 id="accuracy-section">Accuracy</h2>' + accuracy_table(report),
        '<h2 id="curves">Cumulative error curves</h2>' + curves_panel(report, ids),
        '<h2 id="views">Scene views</h2>' + views_panel(report, threshold, ids, points),
        '<h2 id="frames">Frames</h2>' + frames_panel(report, threshold, worst),
        '<h2 id="settings">Settings and training</h2>' + settings_panel(report, ids),
    ]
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
