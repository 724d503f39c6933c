"""The run folder (training/run_folder.py) and the progress protocol (progress.py):
the layout, snapshots by step number, config.json's layout version; library calls
report their tasks as documented and draw nothing; rich lives in cli/ only."""

from __future__ import annotations

import ast
import io
import json
import subprocess
import sys
from pathlib import Path

import pytest
from rich.console import Console

import reloc_cli
from helpers.box_scene import BoxScene
from reloc_cli.cli.progress import TrainingBars
from reloc_cli.errors import CheckpointError
from reloc_cli.progress import Recorder
from reloc_cli.synth.config import SynthConfig
from reloc_cli.synth.writer import render_dataset
from reloc_cli.training.config import TrainConfig
from reloc_cli.training.loop import train
from reloc_cli.training.metrics_log import append_metrics
from reloc_cli.training.run_folder import LAYOUT_VERSION, RunFolder, RunMetadata, checkpoint_path

META = RunMetadata("tiny", 48, 64, (0.0, 0.0, 0.0), "box", "ang", 10)


def test_paths_and_the_folder_of_a_checkpoint(tmp_path: Path) -> None:
    run = RunFolder(tmp_path / "run")
    assert run.checkpoint == tmp_path / "run" / "checkpoint.pt"
    assert run.best == tmp_path / "run" / "best.pt"
    assert (run.config_file.name, run.metrics_file.name) == ("config.json", "metrics.jsonl")
    assert run.snapshot_path(250) == tmp_path / "run" / "snapshots" / "iter-0000250.pt"
    assert run.latest_checkpoint() is None and run.best_checkpoint() is None
    assert run.snapshots() == [] and run.metrics() == [] and not run.has_config()
    (tmp_path / "run").mkdir()
    assert checkpoint_path(tmp_path / "run") == run.checkpoint
    assert checkpoint_path(run.best) == run.best
    for file in (run.checkpoint, run.best, run.snapshot_path(7)):
        assert RunFolder.of(file) == run
    assert RunFolder.of(tmp_path / "run") == run
    assert RunFolder.of(tmp_path / "elsewhere" / "model.pt") == RunFolder(tmp_path / "elsewhere")


def test_snapshots_by_step_number(tmp_path: Path) -> None:
    run = RunFolder(tmp_path)
    run.snapshot_dir.mkdir()
    for name in ("iter-0000010.pt", "iter-0000002.pt", "iter-12345678.pt"):
        (run.snapshot_dir / name).write_bytes(b"x")
    for other in ("notes.txt", ".iter-0000003.pt.abc.tmp", "iter-x.pt"):
        (run.snapshot_dir / other).write_bytes(b"x")
    (run.snapshot_dir / "iter-0000004.pt").mkdir()  # a folder is no snapshot
    found = run.snapshots()
    assert [s.iteration for s in found] == [2, 10, 12345678]
    assert [s.path.name for s in found] == [
        "iter-0000002.pt",
        "iter-0000010.pt",
        "iter-12345678.pt",
    ]


def test_config_json_carries_the_layout_version(tmp_path: Path) -> None:
    run = RunFolder(tmp_path)
    config = TrainConfig(scene_path=tmp_path / "s.h5", out_dir=tmp_path, iterations=7)
    run.write_config(config, META, {"iterations_done": 7})
    data = json.loads(run.config_file.read_text())
    assert data["layout"] == LAYOUT_VERSION == 1
    stored = run.stored()
    assert (stored.layout, stored.meta["scene_name"], stored.result) == (
        1,
        "box",
        {"iterations_done": 7},
    )
    assert run.config().optim.iterations == 7
    del data["layout"]  # a run folder written before the version was recorded
    run.config_file.write_text(json.dumps(data))
    assert run.stored().layout == 1 and run.config().optim.iterations == 7
    data["layout"] = LAYOUT_VERSION + 1
    run.config_file.write_text(json.dumps(data))
    with pytest.raises(CheckpointError, match="layout 2 is not supported") as info:
        run.stored()
    assert info.value.path == run.config_file
    run.config_file.write_text("{not json")
    with pytest.raises(CheckpointError, match=r"config\.json is unreadable"):
        run.stored()
    run.config_file.write_text(json.dumps({"something": "else"}))
    with pytest.raises(CheckpointError, match=r"not a run's config\.json"):
        run.stored()


def test_last_training_metrics_pass_over_validation_lines(tmp_path: Path) -> None:
    run = RunFolder(tmp_path)
    assert run.last_training_metrics() is None
    append_metrics(run.metrics_file, {"iteration": 4, "stage": "main", "wall_s": 1.0, "loss": 2.0})
    append_metrics(run.metrics_file, {"iteration": 8, "stage": "main", "wall_s": 2.0, "loss": 1.0})
    append_metrics(run.metrics_file, {"iteration": 8, "wall_s": 2.1, "val_5cm5deg": 0.5})
    append_metrics(run.metrics_file, {"iteration": 8, "event": "validation frames folded"})
    assert [r["iteration"] for r in run.metrics()] == [4, 8, 8, 8]
    assert run.last_training_metrics() == {
        "iteration": 8,
        "stage": "main",
        "wall_s": 2.0,
        "loss": 1.0,
    }


def test_training_reports_its_tasks_and_fills_the_run_folder(box: BoxScene, tmp_path: Path) -> None:
    config = TrainConfig(
        scene_path=box.path, out_dir=tmp_path / "run", loss="ang", arch="tiny", iterations=12,
        image_height=48, device="cpu", threads=1, log_every=4, checkpoint_every=5,
        keep_checkpoints=True,
    )  # fmt: skip
    events = Recorder()
    result = train(config, events)
    assert events.tasks() == ["loading images", "training"]
    train_frames = len(box.scene.split_indices("train"))
    assert events.total("loading images") == events.done("loading images") == train_frames
    assert events.total("training") == events.done("training") == 12
    assert events.ended("loading images") and events.ended("training")
    steps = [f for kind, task, f in events.events if kind == "update" and task == "training"]
    assert len(steps) == 12 and all("loss" in f and "valid_share" in f for f in steps)
    run = RunFolder(tmp_path / "run")
    assert run.latest_checkpoint() == result.checkpoint
    assert [s.iteration for s in run.snapshots()] == [5, 10, 12]
    assert run.stored().layout == LAYOUT_VERSION and run.config().optim.iterations == 12
    assert run.stored().result["iterations_done"] == 12
    assert run.last_training_metrics()["iteration"] == 12


def test_a_resumed_run_starts_its_task_at_the_steps_done(box: BoxScene, tmp_path: Path) -> None:
    options = dict(
        scene_path=box.path, out_dir=tmp_path / "run", loss="ang", arch="tiny", image_height=48,
        device="cpu", threads=1, log_every=2, checkpoint_every=2,
    )  # fmt: skip
    train(TrainConfig(iterations=4, **options))
    events = Recorder()
    train(TrainConfig(iterations=6, resume=True, **options), events)
    start = next(f for kind, task, f in events.events if kind == "start" and task == "training")
    assert (start["total"], start["done"]) == (6, 4)
    assert events.done("training") == 6


def test_render_dataset_reports_each_frame(tmp_path: Path) -> None:
    config = SynthConfig(
        width=64, height=48, frames_per_sequence=4, train_sequences=1, test_sequences=1, seed=1
    )
    events = Recorder()
    render_dataset(tmp_path / "synth", config, events)
    assert events.tasks() == ["building textures", "rendering"]
    assert events.total("rendering") == events.done("rendering") == 8
    labels = [f["label"] for kind, task, f in events.events if "label" in f]
    assert labels == ["rendering seq-01 (train)", "rendering seq-02 (test)"]
    assert events.ended("rendering")


def test_the_training_bars_draw_the_events() -> None:
    out = io.StringIO()
    with TrainingBars(console=Console(file=out, width=120)) as bars:
        bars.start("loading images", 3)
        bars.update("loading images", advance=3)
        bars.start("training", 10, 2)
        for _ in range(8):
            bars.update("training", advance=1, loss=0.5, valid_share=0.25)
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("loading images") and "3/3" in lines[0]
    assert "10/10" in lines[1] and "loss 0.5" in lines[1] and "valid 25%" in lines[1]
    out = io.StringIO()
    with TrainingBars(console=Console(file=out, width=120)) as bars:
        bars.start("training", 1000, budget_minutes=2.5)
        bars.update("training", done=400, loss=1.0, valid_share=0.5)
    assert "training (2.5 min budget, per mille)" in out.getvalue() and "400/1000" in out.getvalue()
    out = io.StringIO()
    with TrainingBars(enabled=False, console=Console(file=out)) as bars:
        bars.start("training", 10)
        bars.update("training", advance=1, loss=1.0)
    assert out.getvalue() == ""


def _rich_imports(path: Path) -> list[str]:
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module]
        found += [f"{path.name}:{node.lineno}" for n in names if n.split(".")[0] == "rich"]
    return found


def test_rich_is_imported_in_cli_only() -> None:
    package = Path(reloc_cli.__file__).parent
    library = [p for p in package.rglob("*.py") if "cli" not in p.relative_to(package).parts[:1]]
    assert len(library) > 50
    assert [hit for p in library for hit in _rich_imports(p)] == []
    assert _rich_imports(package / "cli" / "progress.py")  # the scan sees an import


def test_library_modules_load_without_rich() -> None:
    modules = [
        "reloc_cli.training.loop",
        "reloc_cli.localization.localize",
        "reloc_cli.scene.prepare",
        "reloc_cli.synth.writer",
        "reloc_cli.evaluation.html",
        "reloc_cli.evaluation.render",
        "reloc_cli.export.points",
        "reloc_cli.demo_scene",
    ]
    code = f"import importlib, sys\nfor m in {modules!r}: importlib.import_module(m)\n"
    code += "print(sorted(m for m in sys.modules if m.split('.')[0] == 'rich'))"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=300
    )
    assert out.stdout.strip() == "[]"
