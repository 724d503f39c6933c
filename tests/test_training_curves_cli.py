"""`reloc train` redraws curves.png at each checkpoint; --no-plots and a missing
matplotlib (one note, how to install it) leave the run itself unchanged."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from typer.testing import CliRunner

from helpers.box_scene import BoxScene
from helpers.cli import TINY as TINY_RUN
from reloc_cli.cli import train as train_cli
from reloc_cli.cli.app import app
from reloc_cli.evaluation import plots
from reloc_cli.training.checkpoint import read_checkpoint

TINY = [*TINY_RUN, "--log-every", "2", "--checkpoint-every", "3"]


BOX_OPTIONS = {"train_per_sequence": 4, "test_frames": 1}  # the box fixture's room


def invoke(*args: Any) -> Any:
    return CliRunner().invoke(app, ["train", *map(str, args)])


def test_curves_png_at_each_checkpoint(box: BoxScene, tmp_path: Path, monkeypatch) -> None:
    seen: list[int] = []
    real = train_cli.curves_writer

    def spy(run_dir: Path, enabled: bool = True):
        write = real(run_dir, enabled)
        assert write is not None

        def hook(iteration: int) -> None:
            write(iteration)
            seen.append(iteration)
            assert (Path(run_dir) / "curves.png").stat().st_size > 5000  # drawn by now

        return hook

    monkeypatch.setattr(train_cli, "curves_writer", spy)
    run = tmp_path / "run"
    result = invoke(box.path, "--out", run, "--loss", "ang", "--iterations", 7, *TINY)
    assert result.exit_code == 0, result.output
    assert seen == [3, 6, 7]  # every checkpoint, the last one included
    assert (run / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_no_plots_writes_none(box: BoxScene, tmp_path: Path) -> None:
    run = tmp_path / "run"
    result = invoke(box.path, "--out", run, "--iterations", 4, "--no-plots", *TINY)
    assert result.exit_code == 0, result.output
    assert read_checkpoint(run)["iteration"] == 4
    assert not (run / "curves.png").exists()


def test_without_matplotlib_says_once_how_to_install(
    box: BoxScene, tmp_path: Path, monkeypatch
) -> None:
    monkeypatch.setattr(plots, "matplotlib_available", lambda: False)
    run = tmp_path / "run"
    result = invoke(box.path, "--out", run, "--iterations", 7, *TINY)
    assert result.exit_code == 0, result.output
    assert result.stderr.count("pip install 'reloc-cli[plot]'") == 1, result.stderr
    assert "--no-plots silences this" in result.stderr
    assert not (run / "curves.png").exists() and read_checkpoint(run)["iteration"] == 7
