"""What the bad-input tests (tests/test_bad_input_*.py, issue 13) share.

Every error case checks the same things: exit code 1, exactly one line on
stderr naming the file or option (``one_line``), no traceback, and nothing
replaced or left half-written (inputs byte for byte as before: ``digest``; no
temporaries: ``temporaries``). The fixtures here (conftest.py loads this module
as a plugin) are ``trained``, a finished run on the box room of ``BAD_INPUT_BOX``,
its ``run_copy``, and a small ``dataset``; a bad-input module that takes ``box``
sets ``BOX_OPTIONS = BAD_INPUT_BOX``, so that its box is the one ``trained`` saw.
"""

from __future__ import annotations

import hashlib
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from helpers.box_scene import BoxScene
from helpers.datasets import make_dsac
from reloc_cli.cli.app import app
from reloc_cli.cli.common import Loaders
from reloc_cli.localization.pose_file import PoseRecord, write_pose_file
from reloc_cli.training.config import TrainConfig
from reloc_cli.training.loop import train

BAD_INPUT_BOX = {"train_per_sequence": 4, "test_frames": 2}
"""The bad-input modules' box room: ``build_box_scene`` with these options."""


# ---- helpers ---------------------------------------------------------------------------


def invoke(*args: Any, loaders: Loaders | None = None) -> Any:
    return CliRunner().invoke(app, [str(a) for a in args], obj=loaders)


def one_line(result: Any, *needles: Any, code: int = 1) -> str:
    """The single stderr line of a failed command, checked to hold every needle."""
    assert result.exit_code == code, result.output
    assert "Traceback" not in result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    for needle in needles:
        assert str(needle) in lines[0], lines[0]
    return lines[0]


def digest(folder: Path) -> dict[str, str]:
    """Every file under ``folder`` (or the file itself) -> sha1 of its bytes."""
    folder = Path(folder)
    files = [folder] if folder.is_file() else sorted(p for p in folder.rglob("*") if p.is_file())
    return {str(p): hashlib.sha1(p.read_bytes()).hexdigest() for p in files}


def temporaries(folder: Path) -> list[Path]:
    return sorted(p for p in Path(folder).rglob(".*.tmp"))


def truncate(path: Path, keep: float = 0.6) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


# ---- shared inputs -------------------------------------------------------------------


def tiny_config(box: BoxScene, out: Path, **kw: Any) -> TrainConfig:
    options: dict[str, Any] = {
        "arch": "tiny",
        "iterations": 3,
        "image_height": 48,
        "device": "cpu",
        "threads": 1,
        "checkpoint_every": 2,
        "log_every": 1,
    }
    return TrainConfig(scene_path=box.path, out_dir=out, **{**options, **kw})


@pytest.fixture(scope="session")
def trained(box_scenes: Callable[..., BoxScene], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished 3-step run of the tiny net on the bad-input box (copy it before changing it)."""
    run = tmp_path_factory.mktemp("trained") / "run"
    train(tiny_config(box_scenes(**BAD_INPUT_BOX), run))
    return run


@pytest.fixture
def run_copy(trained: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(trained, tmp_path / "run"))


@pytest.fixture
def dataset(tmp_path: Path) -> Path:
    """A small DSAC*-layout dataset (3 train, 2 test frames of 40x30)."""
    make_dsac(tmp_path / "data", counts=(3, 2))
    return tmp_path / "data"


def gt_poses(box: BoxScene, path: Path) -> Path:
    """The box scene's test frames as a pose file (exact poses)."""
    records = [
        PoseRecord(f.name, f.cam_from_world, 100, 1.0)
        for f in box.scene.frames
        if f.split == "test"
    ]
    write_pose_file(path, records)
    return path
