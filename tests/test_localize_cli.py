"""`reloc localize` through CliRunner: success with a stand-in and a real checkpoint, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from helpers.cli import one_error_line
from helpers.stand_in_model import make_images, stand_in_model
from reloc_cli.cli.app import app
from reloc_cli.cli.common import Loaders
from reloc_cli.localization.pose_file import read_pose_file
from reloc_cli.model.networks import build_network
from reloc_cli.scene.data import CovisibilityTable, SceneData
from reloc_cli.scene.io import save_scene
from reloc_cli.scene.schema import ATTR_VERSION
from reloc_cli.training.checkpoint import save_checkpoint
from reloc_cli.training.config import TrainConfig
from reloc_cli.training.run_folder import RunMetadata

K = np.array([[260.0, 0.0, 150.0], [0.0, 275.0, 131.0], [0.0, 0.0, 1.0]])


def invoke(*args, loaders: Loaders | None = None):
    return CliRunner().invoke(app, ["localize", *map(str, args)], obj=loaders)


def assert_one_line_error(result, *fragments: str) -> None:
    line = one_error_line(result)
    for fragment in fragments:
        assert fragment in line, line


@pytest.fixture
def run_dir(tmp_path: Path) -> Path:
    (tmp_path / "run").mkdir()
    return tmp_path / "run"


def test_success_prints_summary(tmp_path, run_dir):
    images = make_images(tmp_path / "img", 2, K)
    stand_in = Loaders(model=lambda p, d: stand_in_model(images))
    out = tmp_path / "poses.txt"
    result = invoke(
        tmp_path / "img", "--model", run_dir, "--out", out, "--K", "260,275,150,131",
        "--threshold", "2.5", "--hypotheses", "128", "--quiet", loaders=stand_in,
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert f"wrote {out}" in result.stdout
    assert [r.status for r in read_pose_file(out)] == ["ok", "ok"]
    side = json.loads((tmp_path / "poses.txt.json").read_text())
    assert side["solver_options"]["hypotheses"] == 128
    # without --quiet: the summary table
    result = invoke(
        tmp_path / "img", "--model", run_dir, "--out", out, "--focal", "260", "--overwrite",
        loaders=stand_in,
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "median solver ms" in result.stdout and "not localized" in result.stdout


def test_real_checkpoint(tmp_path):
    # A tiny network with random weights through the real loader: poses are garbage,
    # but every frame gets a line (ok or failed with a reason) and the run completes.
    make_images(tmp_path / "img", 2, K)
    run = tmp_path / "run"
    net = build_network("tiny", output_offset_3=[0.0, 0.0, 0.0], generator=0)
    config = TrainConfig(scene_path=tmp_path / "scene.h5", out_dir=run, arch="tiny")
    meta = RunMetadata("tiny", 120, 160, (0.0, 0.0, 0.0), "nowhere", "ang", 10)
    save_checkpoint(
        run / "checkpoint.pt",
        model_state=net.state_dict(),
        optimizer_state={},
        sampler_state={"state": torch.zeros(1)},
        iteration=7,
        config=config,
        meta=meta,
    )
    out = tmp_path / "poses.txt"
    result = invoke(tmp_path / "img", "--model", run, "--out", out, "--focal", "260", "-q",
                    "--device", "cpu", "--batch-size", "2")  # fmt: skip
    assert result.exit_code == 0, result.output
    records = read_pose_file(out)
    assert len(records) == 2
    assert all(r.status == "ok" or r.status.startswith("failed:") for r in records)
    side = json.loads((tmp_path / "poses.txt.json").read_text())
    assert side["arch"] == "tiny" and side["iteration"] == 7 and side["scene_name"] == "nowhere"
    assert [f["input_size"] for f in side["frames"]] == [[160, 120], [160, 120]]


def test_missing_model(tmp_path):
    images = make_images(tmp_path / "img", 1, K)
    result = invoke(images[0].path, "--model", tmp_path / "nope", "--out", tmp_path / "p.txt",
                    "--focal", "260")  # fmt: skip
    assert_one_line_error(result, "model not found", "nope")
    assert not (tmp_path / "p.txt").exists()


def test_corrupt_checkpoint(tmp_path):
    images = make_images(tmp_path / "img", 1, K)
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "checkpoint.pt").write_bytes(b"not a checkpoint")
    result = invoke(images[0].path, "--model", tmp_path / "run", "--out", tmp_path / "p.txt",
                    "--focal", "260")  # fmt: skip
    assert_one_line_error(result, "checkpoint.pt")


def test_undecodable_image(tmp_path, run_dir):
    bad = tmp_path / "img" / "bad.png"
    bad.parent.mkdir()
    bad.write_bytes(b"this is not an image")
    result = invoke(bad, "--model", run_dir, "--out", tmp_path / "p.txt", "--focal", "260")
    assert_one_line_error(result, "bad.png", "decode")
    # A valid PNG header over a broken body decodes only at localize time: that image
    # is written as failed, the others are localized (tests/test_bad_input_localize.py).
    good = make_images(tmp_path / "img2", 1, K)[0]
    broken = tmp_path / "img2" / "broken.png"
    broken.write_bytes(good.path.read_bytes()[:40])
    stand_in = Loaders(model=lambda p, d: stand_in_model([good]))
    result = invoke(tmp_path / "img2", "--model", run_dir, "--out", tmp_path / "p.txt",
                    "--focal", "260", loaders=stand_in)  # fmt: skip
    assert result.exit_code == 0, result.output
    status = {r.name: r.status for r in read_pose_file(tmp_path / "p.txt")}
    assert status == {"broken.png": "failed:unreadable-image", good.path.name: "ok"}


def _scene(tmp_path: Path) -> Path:
    return save_scene(
        tmp_path / "scene.h5",
        SceneData(
            name="empty",
            root=tmp_path,
            frames=[],
            neighbour_offsets_F1=np.zeros(1, np.int64),
            neighbour_index=np.zeros(0, np.int64),
            covis=CovisibilityTable.empty(0),
        ),
    )


def test_wrong_scene_files(tmp_path, run_dir):
    scene = _scene(tmp_path)
    with h5py.File(scene, "r+") as h5:
        h5.attrs[ATTR_VERSION] = 99
    result = invoke("--scene", scene, "--model", run_dir, "--out", tmp_path / "p.txt")
    assert_one_line_error(result, "scene.h5", "version 99")
    text = tmp_path / "notes.h5"
    text.write_text("hello\n")
    result = invoke("--scene", text, "--model", run_dir, "--out", tmp_path / "p.txt")
    assert_one_line_error(result, "notes.h5", "not an HDF5 file")
    result = invoke("--scene", tmp_path / "missing.h5", "--model", run_dir, "--out",
                    tmp_path / "p.txt")  # fmt: skip
    assert_one_line_error(result, "missing.h5")


def test_scene_without_the_split(tmp_path, run_dir):
    result = invoke("--scene", _scene(tmp_path), "--model", run_dir, "--out", tmp_path / "p.txt")
    assert_one_line_error(result, "no 'test' frames")


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        ([], "nothing to localize"),
        (["IMG"], "--focal F or --K"),
        (["IMG", "--focal", "260", "--K", "1,1,1,1"], "pass one of --focal, --K and --camera"),
        (["IMG", "--K", "1,2"], "fx,fy,cx,cy"),
        (["IMG", "--focal", "260", "--solver", "magic"], "ours, opencv, pycolmap"),
        (["IMG", "--focal", "260", "--threshold", "0"], "threshold"),
        (["IMG", "--focal", "260", "--batch-size", "0"], "--batch-size"),
    ],
)
def test_bad_options(tmp_path, run_dir, args, fragment):
    img = make_images(tmp_path / "img", 1, K)[0].path
    args = [img if a == "IMG" else a for a in args]
    result = invoke(*args, "--model", run_dir, "--out", tmp_path / "p.txt")
    assert_one_line_error(result, fragment)
