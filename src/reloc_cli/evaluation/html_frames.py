"""The HTML report's frames panel: per run, thumbnails of the worst frames (largest
error relative to the threshold) and a sortable table of every frame, with its
errors, inliers, inlier ratio and status (``evaluation.html_status``)."""

from __future__ import annotations

import base64
from collections.abc import Mapping, Sequence
from html import escape
from pathlib import Path
from typing import Any

import cv2

from reloc_cli.evaluation.html_status import (
    STATUS_NOT_LOCALIZED,
    STATUS_OUTSIDE,
    STATUS_WITHIN,
    error_ratio,
    frame_status,
    status_text,
)
from reloc_cli.evaluation.html_table import td
from reloc_cli.evaluation.report import Report, RunReport
from reloc_cli.evaluation.runs import GroundTruth
from reloc_cli.evaluation.summary import Threshold

WORST_FRAMES = 8
THUMB_WIDTH = 200


def _valid_points(source_meta: Mapping[str, Any]) -> dict[str, int]:
    out = {}
    for f in source_meta.get("frames", []) or []:
        if isinstance(f, dict) and isinstance(f.get("valid_points"), int):
            out[str(f.get("name"))] = f["valid_points"]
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
                "text": status_text(e, threshold),
            }
        )
    return facts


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
        text = (
            f["text"] if e.failed else f"{f['text']}: {100 * e.t_err_m:.1f} cm, {e.r_err_deg:.2f}°"
        )
        cards.append(
            f'<figure class="thumb {f["status"].replace(" ", "-")}">{img}<figcaption>'
            f"<b>{escape(e.name)}</b><br>{escape(text)}</figcaption></figure>"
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
            + td(e.scene, e.scene)
            + td(e.name, e.name)
            + td(t, 100 * e.t_err_m)
            + td(r, e.r_err_deg)
            + td("–" if inl is None else str(inl), -1 if inl is None else inl)
            + td("–" if ratio is None else f"{100 * ratio:.0f}%", -1 if ratio is None else ratio)
            + td(f["text"], f["status"])
            + "</tr>"
        )
    return (
        f'<table class="frames sortable" data-run="{escape(label)}">{head}'
        f"<tbody>{''.join(rows)}</tbody></table>"
    )


def frames_panel(report: Report, threshold: Threshold, worst: int = WORST_FRAMES) -> str:
    """Per run (the first open, others folded): the status counts, the ``worst``
    frames' thumbnails and the table of all frames."""
    parts = []
    for i, run in enumerate(report.runs):
        facts = _frame_facts(run, report.ground_truth, threshold)
        open_attr = " open" if i == 0 else ""
        statuses = (STATUS_WITHIN, STATUS_OUTSIDE, STATUS_NOT_LOCALIZED)
        n = {s: sum(f["status"] == s for f in facts) for s in statuses}
        thr = escape(threshold.display)
        parts.append(
            f"<details{open_attr}><summary>{escape(run.label)}: {n[STATUS_WITHIN]} {STATUS_WITHIN} "
            f"{thr}; {n[STATUS_OUTSIDE]} {STATUS_OUTSIDE} it; {n[STATUS_NOT_LOCALIZED]} "
            f"{STATUS_NOT_LOCALIZED}</summary><h3>Worst {min(worst, len(facts))} frames</h3>"
            f"{worst_frames(facts, worst)}<h3>All frames</h3>"
            f'<p class="note">Click a column to sort. Status: {STATUS_WITHIN} or {STATUS_OUTSIDE} '
            f"{thr} (a pose), or {STATUS_NOT_LOCALIZED} (no pose; in brackets the solver's "
            "reason, or missing when the run does not list the frame). "
            "Inlier ratio: inliers of the final pose over the network's finite predictions.</p>"
            f'<div class="tablewrap">{frame_table(facts, run.label)}</div></details>'
        )
    return "".join(parts)
