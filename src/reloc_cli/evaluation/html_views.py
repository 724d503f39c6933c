"""The HTML report's scene views: per scene and run, a top and a side view.

They draw the camera centres (training grey, true test centres hollow, estimated
ones filled and joined to the true ones by lines coloured by the frame's error
ratio, ``evaluation.html_status``; not-localized frames as crosses) and optionally
a model's predicted scene points (``evaluation.model_cloud``), in the frame
of ``view_basis``: "up" is minus the mean of the cameras' y axes (OpenCV y points
down), falling back to the direction in which the centres vary least; the first
horizontal axis is the main direction of the training camera centres, the second
completes a right-handed frame. Coordinates are metres from the mean training camera centre.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from html import escape

import numpy as np

from reloc_cli.evaluation.html_status import error_ratio, ratio_colour, status_text
from reloc_cli.evaluation.report import Report, RunReport
from reloc_cli.evaluation.runs import GroundTruth
from reloc_cli.evaluation.summary import Threshold
from reloc_cli.evaluation.svg import Chart, FigureIds, axis_limits
from reloc_cli.geometry import invert_rigid


# ---- scene views --------------------------------------------------------------------------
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
    """Predicted scene points to draw in the views: world xyz (N, 3), metres; colour rgb
    (N, 3), 0-255; the test frames they come from."""

    xyz_N3: np.ndarray
    rgb_N3: np.ndarray
    frames: tuple[str, ...]


def scene_views(
    gt: GroundTruth,
    run: RunReport,
    threshold: Threshold,
    ids: FigureIds,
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
        f"{e.name}: {status_text(e, threshold)}"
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
            axis_limits(frame_pts[:, a]),
            axis_limits(frame_pts[:, b]),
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


def views_panel(
    report: Report,
    threshold: Threshold,
    ids: FigureIds,
    points: Mapping[str, CloudPoints] | None = None,
) -> str:
    """Per scene and run (the first run open, others folded): its two views and a note
    on how to read them."""
    parts = []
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
            parts.append(
                f"<details{open_attr}><summary>{escape(gt.scene)}: {escape(run.label)}</summary>"
                f'<p class="note">Grey: training cameras. Hollow: true centres of the '
                f"{escape(gt.split or 'test')} frames; filled: estimated centres, joined to the "
                "true ones by lines coloured by error (green: a quarter of the threshold, yellow: "
                f"on it, red: 4x it); crosses: not localized.{escape(cloud_note)}</p>"
                f'<div class="figs">{figs}</div></details>'
            )
    return "".join(parts)
