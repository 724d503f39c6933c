"""`reloc report --html`: the page is self-contained, and in headless Chromium it renders
without console errors, holds the same 5cm/5° figure as `--format json`, and has its figures.

The browser test needs Debian's `chromium` (`.ci/run` installs it when missing); outside
CI (RELOC_REQUIRE_BROWSER unset) it skips, saying why. Its screenshot is written next to
the report in the test's folder (the path is printed; pytest -s shows it).
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from helpers.browser import Chromium, find_chromium
from helpers.report_case import config as case_config
from helpers.report_case import write_case
from helpers.report_world import FAILING, N_TEST, N_TRAIN, World, build_world
from reloc_cli.cli.app import app
from reloc_cli.cli.common import Loaders
from reloc_cli.evaluation import build_report
from reloc_cli.evaluation.curves import training_curves, write_training_curves
from reloc_cli.evaluation.html import render_html
from reloc_cli.evaluation.html_status import (
    STATUS_NOT_LOCALIZED,
    STATUS_OUTSIDE,
    STATUS_WITHIN,
    error_ratio,
    frame_status,
    status_text,
)
from reloc_cli.evaluation.html_views import view_basis
from reloc_cli.evaluation.report import ReportConfig
from reloc_cli.evaluation.svg import Chart, nice_ticks
from reloc_cli.training.metrics_log import read_metrics


def invoke(*args, loaders: Loaders | None = None):
    return CliRunner().invoke(app, ["report", *map(str, args)], obj=loaders)


@pytest.fixture
def world(tmp_path: Path) -> World:
    return build_world(tmp_path)


def html_report(world: World, *extra) -> tuple[Path, dict]:
    out = world.root / "report.html"
    result = invoke(
        world.poses, "--scene", world.scene, "--html", out, *extra, loaders=world.loaders
    )
    assert result.exit_code == 0, result.output
    assert f"wrote {out}" in result.stderr
    as_json = invoke(world.poses, "--scene", world.scene, "--format", "json")
    assert as_json.exit_code == 0, as_json.output
    return out, json.loads(as_json.stdout)


def test_page_is_self_contained(world: World) -> None:
    out, _ = html_report(world, "--model", world.run)
    page = out.read_text()
    # no external resources: no links, no remote scripts, images, fonts or imports
    assert "<link" not in page and "@import" not in page and "@font-face" not in page
    assert not re.search(r"""(src|href)\s*=\s*["'](?!data:|#)""", page)
    assert not re.search(r"url\((?!#)", page)
    urls = set(re.findall(r"https?://[^\s\"'<>)]+", page))
    assert urls <= {"http://www.w3.org/2000/svg"}  # the SVG namespace, never fetched
    assert "default-src 'none'" in page  # the CSP forbids requests as well


def test_page_content(world: World) -> None:
    out, data = html_report(world, "--model", world.run)
    page = out.read_text()
    pct = data["runs"][0]["complete"]["within_pct"]["5cm,5deg"]
    assert pct == pytest.approx(100.0 * (N_TEST - 1) / N_TEST)
    assert f'data-scene="Complete" data-threshold="5cm,5deg" data-pct="{pct!r}"' in page
    assert f">{pct:.1f}% (" in page
    for figure in ("cumulative-translation", "cumulative-rotation", "view-top", "view-side"):
        assert f'data-figure="{figure}"' in page
    for panel in ("loss", "lr", "accuracy", "reprojection", "validation"):  # metrics.jsonl
        assert f'data-figure="training-{panel}"' in page
    assert page.count('<img alt="') == N_TEST  # thumbnails: all 6 frames are among the worst 8
    assert "not localized (too-few-valid-points)" in page
    assert "ang+multi: single x 1.0 for iterations [0, 400): ang (Eq. 2)" in page
    assert "multi x 60.0 for iterations [0, 400): multi-view (Eq. 4)" in page
    assert "tri x 1000.0 for iterations [0, 100)" in page
    assert "100 iterations, lambda_tri 1000.0 px/m" in page  # the warm start
    assert "2 frames held out, every 200 steps" in page
    assert "hypotheses 64, threshold_px 3.0" in page  # the solver settings of the side file
    assert 'class="cloud"' in page  # --model: the point cloud


def test_without_model_no_cloud_and_model_needs_html(world: World) -> None:
    out, _ = html_report(world)
    assert 'class="cloud"' not in out.read_text()
    result = invoke(world.poses, "--scene", world.scene, "--model", world.run)
    assert result.exit_code == 1 and "pass --html too" in result.stderr
    missing = world.root / "no-run"
    result = invoke(world.poses, "--scene", world.scene, "--html", out, "--model", missing)
    assert result.exit_code == 1 and result.stdout == ""  # refused before any work
    assert result.stderr.strip().splitlines() == [f"error: {missing}: model not found "
                                                  "(expected a run folder or a checkpoint)"]  # fmt: skip


def test_two_runs_side_by_side(tmp_path: Path, monkeypatch) -> None:
    run, loader = write_case(tmp_path)
    report = build_report(case_config(tmp_path, run), scene_loader=loader)
    other = build_report(
        ReportConfig(
            runs=(run, run / "beta.txt"),
            scenes=(tmp_path / "alpha.h5", tmp_path / "beta.h5"),
            labels=("full", "beta-only"),
        ),
        scene_loader=loader,
    )
    page = render_html(other)
    assert page.count('data-threshold="5cm,5deg"') == 2 * 3  # 2 runs x (2 scenes + Complete)
    assert 'data-run="full" data-scene="Complete"' in page
    assert 'data-run="beta-only" data-scene="Complete"' in page
    cum = re.search(r'<svg[^>]*data-figure="cumulative-translation".*?</svg>', page).group(0)
    assert cum.count("<polyline") == 2  # one line per run
    assert page.count('data-figure="view-top"') == 2 * 2  # per scene and run
    assert "no run folder with config.json found" in page
    assert render_html(report).count("<details") == 2 + 1  # views of 2 scenes, 1 frame table


def test_frame_status_and_ratio() -> None:
    from reloc_cli.evaluation import DEFAULT_THRESHOLD as T
    from reloc_cli.evaluation import FrameError

    ok = FrameError("s", "a", 0.01, 1.0, False)
    far = FrameError("s", "b", 0.2, 1.0, False)
    lost = FrameError("s", "c", math.inf, math.inf, True, "too-few-inliers")
    assert [frame_status(e, T) for e in (ok, far, lost)] == [
        STATUS_WITHIN,
        STATUS_OUTSIDE,
        STATUS_NOT_LOCALIZED,
    ]
    assert [status_text(e, T) for e in (ok, far, lost)] == [
        "within 5cm, 5°",
        "outside 5cm, 5°",
        "not localized (too-few-inliers)",
    ]
    assert error_ratio(ok, T) == pytest.approx(0.2) and error_ratio(far, T) == pytest.approx(4)
    assert math.isinf(error_ratio(lost, T))


def test_view_basis_finds_up_from_the_cameras() -> None:
    rng = np.random.default_rng(0)
    # cameras looking horizontally, y axis (down in OpenCV) = world -z: up is +z
    centres = rng.normal(size=(20, 3)) * [3.0, 1.0, 0.1]
    down = np.tile([0.0, 0.0, -1.0], (20, 1))
    origin, axes = view_basis(centres, down)
    np.testing.assert_allclose(axes[2], [0, 0, 1], atol=1e-12)
    assert abs(axes[0] @ [1, 0, 0]) > 0.95  # the main direction of the centres
    np.testing.assert_allclose(axes @ axes.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(np.cross(axes[0], axes[1]), axes[2], atol=1e-12)
    np.testing.assert_allclose(origin, centres.mean(axis=0))


def test_chart_maps_data_to_pixels() -> None:
    c = Chart("c", (0.0, 10.0), (0.0, 100.0), width=200, height=100, margin=(0, 0, 0, 0))
    assert float(c.px(5.0)) == 100.0 and float(c.py(100.0)) == 0.0 and float(c.py(0.0)) == 100.0
    log = Chart(
        "l", (0.0, 1.0), (1e-3, 1e1), width=100, height=100, log_y=True, margin=(0, 0, 0, 0)
    )
    assert float(log.py(1e-1)) == pytest.approx(50.0)
    eq = Chart(
        "e", (0.0, 1.0), (0.0, 4.0), width=100, height=100, equal_aspect=True, margin=(0, 0, 0, 0)
    )
    assert eq.x_range[1] - eq.x_range[0] == pytest.approx(eq.y_range[1] - eq.y_range[0])
    assert nice_ticks(0, 20) == [0, 5, 10, 15, 20]


def test_training_curves_panels_and_png(world: World) -> None:
    curves = training_curves(read_metrics(world.run / "metrics.jsonl"))
    keys = [p.key for p in curves.panels]
    assert keys == ["loss", "lr", "accuracy", "reprojection", "validation"]
    loss = curves.panels[0]
    assert [s.name for s in loss.series] == ["loss", "single", "multi"] and loss.log_y
    assert curves.stage_changes == ((150, "main"),)  # warm -> main
    share, val = curves.panels[2].series
    assert share.name == "valid share" and np.nanmax(share.values) == pytest.approx(100.0)
    assert val.name == "validation within 5cm, 5°"
    assert val.values[np.isfinite(val.values)].tolist() == pytest.approx([25.0, 50.0])
    t, r = curves.panels[4].series
    assert t.values[np.isfinite(t.values)].tolist() == pytest.approx([1.0, 0.5])  # cm
    assert r.values[np.isfinite(r.values)].tolist() == pytest.approx([0.5, 0.25])  # degrees
    path = write_training_curves(world.run)
    assert path == world.run / "curves.png" and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert write_training_curves(world.root / "empty") is None


def browser_or_skip() -> str:
    exe = find_chromium()
    if exe is None:
        if os.environ.get("RELOC_REQUIRE_BROWSER") == "1":
            pytest.fail("RELOC_REQUIRE_BROWSER=1 but chromium is not installed")
        pytest.skip("chromium not installed (apt-get install chromium; .ci/run installs it)")
    return exe


def test_report_in_headless_chromium(world: World) -> None:
    exe = browser_or_skip()
    out, data = html_report(world, "--model", world.run)
    pct = data["runs"][0]["complete"]["within_pct"]["5cm,5deg"]
    with Chromium(exe, 1200, 900) as browser:
        browser.open(out)
        assert browser.problems == []  # no console errors, exceptions or failed loads
        fetched = [u for u in browser.requests if not u.startswith("data:")]
        assert fetched == [out.resolve().as_uri()]  # nothing fetched but the page itself
        cell = browser.evaluate(
            "(() => { const c = document.querySelector("
            "'td.cell[data-scene=\"Complete\"]'); return [c.textContent, c.dataset.pct]; })()"
        )
        assert float(cell[0].split("%")[0]) == pytest.approx(round(pct, 1))
        assert float(cell[1]) == pytest.approx(pct)
        counts = browser.evaluate(
            "(() => { const n = s => document.querySelectorAll(s).length; return {"
            "cum: n('svg[data-figure^=cumulative]'), top: n('svg[data-figure=view-top]'),"
            "side: n('svg[data-figure=view-side]'), training: n('svg[data-figure^=training-]'),"
            "truth: n('svg[data-figure=view-top] g.true circle'),"
            "est: n('svg[data-figure=view-top] g.estimated circle'),"
            "cloud: n('svg[data-figure=view-top] g.cloud circle'),"
            "thumbs: Array.from(document.querySelectorAll('figure.thumb img'))"
            ".filter(i => i.complete && i.naturalWidth > 0).length,"
            "rows: n('table.frames tbody tr')}; })()"
        )
        assert counts["cum"] == 2 and counts["top"] == 1 and counts["side"] == 1
        assert counts["training"] == 5
        assert counts["truth"] == N_TEST and counts["est"] == N_TEST - 1  # one not localized
        assert counts["cloud"] > 100 and counts["thumbs"] == N_TEST and counts["rows"] == N_TEST
        box = browser.evaluate(
            "(() => { const r = document.querySelector('svg[data-figure=view-top]')"
            ".getBoundingClientRect(); return [r.width, r.height]; })()"
        )
        assert box[0] > 300 and box[1] > 200  # drawn at its size, not collapsed
        # sorting: click "Rotation error" (ascending), then again (descending)
        script = (
            "(() => { const th = document.querySelectorAll('table.frames th')[3]; th.click();"
            "const a = Array.from(document.querySelectorAll('table.frames tbody tr'))"
            ".map(r => parseFloat(r.cells[3].dataset.sort)); th.click();"
            "const d = Array.from(document.querySelectorAll('table.frames tbody tr'))"
            ".map(r => parseFloat(r.cells[3].dataset.sort)); return [a, d]; })()"
        )
        asc, desc = browser.evaluate(script)
        finite = [v for v in asc if v is not None and math.isfinite(v)]
        assert finite == sorted(finite) and len(finite) == N_TEST - 1
        assert asc[-1] is None or not math.isfinite(asc[-1])  # not localized sorts last
        assert [v for v in desc if v is not None and math.isfinite(v)] == sorted(finite)[::-1]
        assert browser.problems == []
        shot = browser.screenshot(out.with_suffix(".png"))
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 20_000
    print(f"screenshot: {shot}")
    assert FAILING < N_TEST and N_TRAIN > 0
