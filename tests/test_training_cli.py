"""`reloc train` through CliRunner: a tiny run, resume, Ctrl-C, and bad input."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import torch
from typer.testing import CliRunner

from helpers.box_scene import BoxScene
from helpers.cli import TINY, one_error_line
from reloc_cli.cli.app import app
from reloc_cli.losses.terms import LOSS_SPECS
from reloc_cli.training import loop
from reloc_cli.training.checkpoint import read_checkpoint

BOX_OPTIONS = {"train_per_sequence": 4, "test_frames": 1}  # the box fixture's room


def invoke(*args: Any) -> Any:
    return CliRunner().invoke(app, ["train", *map(str, args)])


def test_tiny_run_then_resume(box: BoxScene, tmp_path: Path) -> None:
    run = tmp_path / "run"
    result = invoke(box.path, "--out", run, "--loss", "ang+multi", "--iterations", 6, *TINY)
    assert result.exit_code == 0, result.output
    assert "reloc train" in result.stdout and "108,459 parameters" in result.stdout
    assert read_checkpoint(run)["iteration"] == 6
    # --resume alone keeps the run's options; --iterations extends it
    result = invoke(box.path, "--out", run, "--resume", "--iterations", 9, "-q")
    assert result.exit_code == 0, result.output
    payload = read_checkpoint(run)
    assert payload["iteration"] == 9
    assert payload["config"]["model"]["arch"] == "tiny" and payload["config"]["loss"] == "ang+multi"


def test_existing_run_without_resume_is_one_line(box: BoxScene, tmp_path: Path) -> None:
    run = tmp_path / "run"
    assert invoke(box.path, "--out", run, "--iterations", 2, *TINY).exit_code == 0
    assert "--resume" in one_error_line(invoke(box.path, "--out", run, "--iterations", 2, *TINY))


def test_missing_scene_file_is_one_line(tmp_path: Path) -> None:
    line = one_error_line(invoke(tmp_path / "missing.h5", "--out", tmp_path / "run", *TINY))
    assert "missing.h5" in line
    assert not (tmp_path / "run" / "checkpoint.pt").exists()


def test_unknown_loss_lists_the_valid_ones(box: BoxScene, tmp_path: Path) -> None:
    line = one_error_line(invoke(box.path, "--out", tmp_path / "run", "--loss", "ang+foo", *TINY))
    assert all(spec in line for spec in LOSS_SPECS)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--crop-size", "160by120"], "--crop-size"),
        (["--crop-size", "20x20"], "multiples of 8"),
        (["--recipe", "slow"], "paper, paper-cambridge, fast"),
        (["--iterations", "0"], "--iterations"),
        (["--device", "tpu"], "device"),
    ],
)
def test_bad_options_are_one_line(
    box: BoxScene, tmp_path: Path, args: list[str], needle: str
) -> None:
    assert needle in one_error_line(invoke(box.path, "--out", tmp_path / "run", *TINY, *args))


def test_ctrl_c_saves_and_exits_130(
    box: BoxScene, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    original = loop.compute_loss
    calls = {"n": 0}

    def interrupt_third(*a: Any, **k: Any) -> Any:
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return original(*a, **k)

    monkeypatch.setattr(loop, "compute_loss", interrupt_third)
    result = invoke(box.path, "--out", tmp_path / "run", "--iterations", 10, *TINY)
    assert result.exit_code == 130, result.output
    assert "--resume" in result.stderr and "Traceback" not in result.output
    assert torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)["iteration"] == 2


def test_a_run_cut_short_by_the_cap_says_what_it_costs() -> None:
    from reloc_cli.cli.train_summary import iterations_text
    from reloc_cli.training.validation import ValidationResult

    assert iterations_text(16000, 16000, None, 14.0) == "16,000 / 16,000"
    assert iterations_text(12000, 16000, None, 14.0) == (
        "12,000 / 16,000 (the 14-minute cap came first; a larger --cap-minutes runs more)"
    )
    seen = ValidationResult(20, 0.35, 0.081, 1.5, 0)
    assert "validation then 35% within 5cm/5°, median 8.1 cm" in iterations_text(
        12000, 16000, None, 14.0, seen
    )
    short = iterations_text(7000, 16000, None, 14.0)
    assert short.startswith("7,000 / 16,000 (the 14-minute cap came first; ")
    assert "--cap-minutes" in short
    assert iterations_text(7000, 16000, 10.0, None) == "7,000 in a 10-minute budget"
