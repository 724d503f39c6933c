"""`reloc prepare` through the CLI: success on a tiny synthetic scene, one-line errors."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from reloc_cli.cli.app import app
from reloc_cli.scene.io import load_scene
from reloc_cli.synth.config import SynthConfig
from reloc_cli.synth.writer import render_dataset


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny") / "room"
    config = SynthConfig(
        width=160, height=120, frames_per_sequence=6, train_sequences=1, test_sequences=1, seed=5
    )
    return render_dataset(root, config)


def test_prepare_succeeds(tiny, tmp_path):
    out = tmp_path / "scene.h5"
    result = CliRunner().invoke(
        app, ["prepare", str(tiny), "--out", str(out), "--neighbours", "2", "--quiet"]
    )
    assert result.exit_code == 0, result.output
    assert "keypoints with correspondences" in result.output
    scene = load_scene(out)
    assert len(scene.split_indices("train")) == 6 and len(scene.split_indices("test")) == 6
    assert scene.provenance["neighbours"] == 2
    assert (tmp_path / "scene.colmap" / "database.db").is_file()  # default workdir beside --out


def test_covis_none(tiny, tmp_path):
    out = tmp_path / "scene.h5"
    result = CliRunner().invoke(
        app, ["prepare", str(tiny), "--out", str(out), "--covis", "none", "-q"]
    )
    assert result.exit_code == 0, result.output
    assert len(load_scene(out).covis.kp_xy_N2) == 0
    assert not (tmp_path / "scene.colmap").exists()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["/no/such/dataset"], "dataset folder not found"),
        (["{tiny}", "--covis", "sift"], "--covis must be one of"),
        (["{tiny}", "--matcher", "vocab"], "--matcher must be one of"),
        (["{tiny}", "--covis", "model"], "no model found"),
    ],
)
def test_errors_are_one_line(tiny, tmp_path, args, needle):
    args = [a.format(tiny=tiny) for a in args]
    result = CliRunner().invoke(app, ["prepare", *args, "--out", str(tmp_path / "s.h5"), "-q"])
    assert result.exit_code == 1
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and needle in lines[0], result.output
    assert "Traceback" not in result.output
    assert not (tmp_path / "s.h5").exists()
