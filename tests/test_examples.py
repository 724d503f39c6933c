"""The example scripts run end to end (tiny settings; the real budgets are for docs)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from reloc_cli.scene.options import PrepareConfig
from reloc_cli.scene.prepare import prepare_scene
from reloc_cli.synth.config import SynthConfig
from reloc_cli.synth.writer import render_dataset

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_compare_losses_writes_a_results_page(tmp_path: Path) -> None:
    config = SynthConfig(
        width=160, height=120, frames_per_sequence=6, train_sequences=2, test_sequences=1
    )
    dataset = render_dataset(tmp_path / "data", config)
    scene = tmp_path / "scene.h5"
    prepare_scene(PrepareConfig(dataset=dataset, out=scene))
    out = tmp_path / "cmp"
    cmd = [sys.executable, str(ROOT / "examples" / "compare_losses.py"), "--out", str(out)]
    cmd += ["--scene", str(scene), "--iterations", "3", "--arch", "tiny", "--threads", "1"]
    cmd += ["--losses", "ang,ang+multi", "--precision", "fp32", "--quiet", "--seeds", "0,1"]
    subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=300)
    page = (out / "results.md").read_text()
    assert "| Scene | ang | ang not localized | ang+multi | ang+multi not localized |" in page
    assert "| Complete |" in page and "3 iterations each" in page
    assert "(but precision fp32)" in page
    assert "Median scene-coordinate error of the test frames" in page
    assert "| ang+multi | " in page and "At the start" in page  # the error table and start
    # the seeds' summary: each seed's share and final coordinate error, mean and spread
    assert "| loss | 5cm/5° seed 0 | 5cm/5° seed 1 | mean | spread | coord err seed 0 |" in page
    row = next(
        line for line in page.splitlines() if line.startswith("| ang+multi | ") and "%" in line
    )
    assert row.count(" m |") == 4, row  # two seeds' errors, their mean and spread
    assert (out / "results.png").stat().st_size > 1000
    for seed in (0, 1):
        assert (out / f"seed-{seed}" / "ang-multi" / "poses.txt").is_file()


@pytest.mark.slow
def test_demo_ends_with_the_html_report(tmp_path: Path) -> None:
    reloc = tmp_path / "reloc"  # the demo calls one executable
    reloc.write_text(f'#!/bin/sh\nexec "{sys.executable}" -m reloc_cli "$@"\n')
    reloc.chmod(0o755)
    out = tmp_path / "demo-out"
    env = {
        **os.environ,
        "DEMO_DIR": str(out),
        "RELOC_BIN": str(reloc),
        "DEMO_SYNTH_ARGS": "--frames 6 --width 160 --height 120",
        # no COLMAP here (it is prepare's own tests' job): no co-visibility, so loss ang
        "DEMO_PREPARE_ARGS": "--covis none -q",
        "DEMO_TRAIN_ARGS": "--loss ang --iterations 3 --arch tiny --precision fp32 -q",
    }
    done = subprocess.run(
        ["bash", str(ROOT / "examples" / "demo.sh")],
        check=True, capture_output=True, text=True, timeout=1200, env=env,
    )  # fmt: skip
    last = done.stdout.strip().splitlines()[-1]
    assert last == f"report: {out.resolve()}/report.html"
    page = (out / "report.html").read_text()
    assert 'data-figure="view-top"' in page and "Point cloud: the final poses" in page
    assert (out / "run" / "curves.png").is_file()


@pytest.mark.slow
def test_hololens_example_runs_both_losses(tmp_path: Path) -> None:
    """examples/hololens.sh in a tiny configuration: a prepared scene in OUT is used as
    it is; both losses train, localize, and one side-by-side report prints."""
    from helpers.box_scene import build_box_scene

    out = tmp_path / "holo-out"
    out.mkdir()
    box = build_box_scene(out, train_per_sequence=4, test_frames=2)
    box.path.rename(out / "scene.h5")
    reloc = tmp_path / "reloc"
    reloc.write_text(f'#!/bin/sh\nexec "{sys.executable}" -m reloc_cli "$@"\n')
    reloc.chmod(0o755)
    env = {
        **os.environ,
        "RELOC_BIN": str(reloc),
        "HOLO_ITERATIONS": "3",
        "HOLO_THREADS": "1",
        "HOLO_TRAIN_ARGS": "--arch tiny --image-height 48 --crop-size 64x48 --precision fp32 -q",
    }
    done = subprocess.run(
        ["bash", str(ROOT / "examples" / "hololens.sh"), str(tmp_path / "no-dataset"), str(out)],
        capture_output=True, text=True, timeout=300, env=env,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    for run in ("ang", "ang-multi"):
        assert (out / run / "poses.txt").is_file()
        assert (out / run / "checkpoint.pt").is_file()
    assert "ang+multi" in done.stdout and "10cm, 10°" in done.stdout
