"""Recipes: `fast` changes only the options docs/training.md lists, and it still learns."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from helpers.box_scene import BoxScene, with_true_depth
from reloc_cli.errors import ConfigError
from reloc_cli.training.checkpoint import stored_config
from reloc_cli.training.config import OPTION_GROUPS, TrainConfig, build_config, recipe_overrides
from reloc_cli.training.loop import train
from reloc_cli.training.metrics_log import read_metrics
from reloc_cli.training.schedule import learning_rate

DOC = Path(__file__).resolve().parents[1] / "docs" / "training.md"


def _value(text: str) -> Any:
    text = text.strip().strip("`")
    if text == "none":
        return None
    if text in ("true", "false"):
        return text == "true"
    if "x" in text and text.replace("x", "").isdigit():
        w, h = text.split("x")
        return (int(w), int(h))
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def documented_recipe() -> dict[str, tuple[Any, Any]]:
    """option field -> (paper value, fast value), from the table in docs/training.md."""
    text = DOC.read_text()
    table = text.split("<!-- recipe-table: start -->")[1].split("<!-- recipe-table: end -->")[0]
    rows = {}
    for line in table.strip().splitlines()[2:]:
        option, paper, fast, _why = (cell.strip() for cell in line.strip("|").split("|"))
        rows[option.strip("`").removeprefix("--").replace("-", "_")] = (_value(paper), _value(fast))
    return rows


def test_paper_recipe_is_the_defaults() -> None:
    assert recipe_overrides("paper") == {}
    config = build_config(Path("s.h5"), Path("run"))
    defaults = TrainConfig(scene_path=Path("s.h5"), out_dir=Path("run"))
    assert config == defaults
    optim = config.optim
    assert (optim.lr, optim.adam_betas, optim.adam_eps) == (1e-4, (0.9, 0.999), 1e-8)
    assert (config.sampler.batch_size, optim.iterations, config.sampler.max_shift) == (
        1,
        600_000,
        8,
    )
    # halved after 180K, 360K, 420K, 480K and 540K of 600K
    lrs = [
        learning_rate(config.optim, it)
        for it in (179_999, 180_000, 360_000, 420_000, 480_000, 540_000)
    ]
    assert lrs == pytest.approx([1e-4, 5e-5, 2.5e-5, 1.25e-5, 6.25e-6, 3.125e-6])


def test_fast_changes_exactly_the_documented_options() -> None:
    documented = documented_recipe()
    fast = recipe_overrides("fast")
    assert set(fast) == set(documented)
    defaults = TrainConfig(scene_path=Path("s.h5"), out_dir=Path("run"))
    for name, (paper_value, fast_value) in documented.items():
        assert defaults.option(name) == paper_value, name
        assert fast[name] == fast_value, name
    config = build_config(Path("s.h5"), Path("run"), recipe="fast")
    changed = {
        name
        for name in [*OPTION_GROUPS, "loss", "recipe"]
        if config.option(name) != defaults.option(name)
    }
    differs = {
        name for name, (paper_value, fast_value) in documented.items() if paper_value != fast_value
    }
    assert changed == differs | {"recipe"}
    assert "loss" not in fast  # the same method, configured for speed


def test_explicit_options_win_over_the_recipe() -> None:
    config = build_config(Path("s.h5"), Path("run"), recipe="fast", lr=1e-4, arch=None)
    assert config.optim.lr == 1e-4 and config.model.arch == "quarter" and config.recipe == "fast"


def test_warmup_and_cosine_schedule() -> None:
    config = TrainConfig(
        scene_path=Path("s.h5"), out_dir=Path("r"), iterations=1000, lr=1e-3,
        warmup_iterations=100, lr_schedule="cosine",
    )  # fmt: skip
    assert learning_rate(config.optim, 0) == pytest.approx(1e-5)
    assert learning_rate(config.optim, 99) == pytest.approx(1e-3)
    assert learning_rate(config.optim, 100) == pytest.approx(1e-3)
    assert learning_rate(config.optim, 550) == pytest.approx(5e-4)
    assert learning_rate(config.optim, 999) < 1e-6


def test_fast_recipe_smoke_run_lowers_the_loss(
    box_scenes: Callable[..., BoxScene], tmp_path: Path
) -> None:
    box = with_true_depth(box_scenes(width=64, height=48, train_per_sequence=6))
    config = build_config(
        box.path, tmp_path / "run", recipe="fast", loss="ang+multi", arch="tiny",
        image_height=48, crop_size=(32, 24), iterations=100, warmup_iterations=10,
        log_every=20, device="cpu", threads=1,
    )  # fmt: skip
    result = train(config)
    assert result.sample_size == (32, 24) and result.iteration == 100
    rows = read_metrics(tmp_path / "run" / "metrics.jsonl")
    losses = [r["loss"] for r in rows]
    assert losses[-1] < 0.9 * losses[0], losses
    assert all(r["depth"] > 0 for r in rows if "depth" in r) and any("depth" in r for r in rows)


def test_fast_on_a_scene_without_dense_depth_says_its_dense_warm_start_is_off(
    box_scenes: Callable[..., BoxScene], tmp_path: Path
) -> None:
    box = box_scenes(width=64, height=48, train_per_sequence=3)  # prepared without depth
    tiny = dict(
        arch="tiny", image_height=48, crop_size=(32, 24), iterations=2, device="cpu", threads=1
    )
    config = build_config(box.path, tmp_path / "run", recipe="fast", loss="ang+multi", **tiny)
    assert config.losses.lambda_depth == 100.0 and config.losses.depth_from_scene
    result = train(config)
    assert result.depth_note is not None and "no dense depth" in result.depth_note
    stored = json.loads((tmp_path / "run" / "config.json").read_text())
    assert stored["config"]["losses"]["lambda_depth"] == 0.0  # the weight used
    assert stored["result"]["dense_warm_start"] == result.depth_note
    asked = build_config(
        box.path, tmp_path / "run2", recipe="fast", loss="ang+multi", lambda_depth=100.0, **tiny
    )
    assert not asked.losses.depth_from_scene
    with pytest.raises(ConfigError, match="pass --lambda-depth 0"):
        train(asked)
    assert not (tmp_path / "run2" / "checkpoint.pt").exists()


def test_fast_warm_start_follows_a_longer_run() -> None:
    longer = build_config(Path("s.h5"), Path("run"), recipe="fast", iterations=24000)
    assert longer.losses.warm_iterations == 24000
    explicit = build_config(
        Path("s.h5"), Path("run"), recipe="fast", iterations=24000, warm_iterations=500
    )
    assert explicit.losses.warm_iterations == 500
    # the paper recipe has no warm start, whatever the length
    assert build_config(Path("s.h5"), Path("run"), iterations=24000).losses.warm_iterations == 0


def test_resuming_a_longer_fast_run_keeps_its_warm_start() -> None:
    stored = build_config(Path("s.h5"), Path("run"), recipe="fast", iterations=24000)
    resumed = build_config(
        Path("s.h5"), Path("run"), recipe="fast", stored=stored, resume=True, iterations=24000
    )
    assert resumed.losses.warm_iterations == 24000 and resumed.run.resume
    assert dataclasses.replace(resumed, resume=False) == stored


def test_an_explicit_image_height_fixes_the_height() -> None:
    assert build_config(Path("s.h5"), Path("run"), recipe="fast").sampler.height_from_scene
    fixed = build_config(Path("s.h5"), Path("run"), recipe="fast", image_height=240)
    assert not fixed.sampler.height_from_scene and fixed.sampler.image_height == 240
    both = build_config(
        Path("s.h5"), Path("run"), recipe="fast", image_height=480, height_from_scene=True
    )
    assert both.sampler.height_from_scene and both.sampler.image_height == 480
    assert not build_config(Path("s.h5"), Path("run")).sampler.height_from_scene  # paper


def test_the_input_height_follows_the_scenes_keypoints_per_cell(
    box_scenes: Callable[..., BoxScene], tmp_path: Path
) -> None:
    from reloc_cli.training.scene_defaults import MIN_KEYPOINTS_PER_CELL, choose_image_height

    dense = box_scenes(width=64, height=48, train_per_sequence=3, keypoint_step=4)
    sparse = box_scenes(width=64, height=48, train_per_sequence=3, keypoint_step=16)
    keep = choose_image_height(dense.scene, dense.scene.split_indices("train"), 48)
    assert keep.keypoints_per_cell >= MIN_KEYPOINTS_PER_CELL and keep.height == 48
    halve = choose_image_height(sparse.scene, sparse.scene.split_indices("train"), 48)
    assert halve.keypoints_per_cell < MIN_KEYPOINTS_PER_CELL and halve.height == 24
    cells = (64 // 8) * (48 // 8)
    assert halve.keypoints_per_cell == pytest.approx(halve.keypoints_per_frame / cells)
    assert "24, not 48" in halve.describe()

    # A fast run on the sparse scene trains at 24 px, records it, and resumes.
    config = build_config(
        sparse.path, tmp_path / "run", recipe="fast", loss="ang+multi", arch="tiny",
        image_height=48, height_from_scene=True, crop_size=(40, 32), iterations=3,
        warmup_iterations=1, log_every=1, device="cpu", threads=1, lambda_depth=0.0,
    )  # fmt: skip
    result = train(config)
    assert result.image_size == (32, 24) and result.sample_size == (32, 24)
    assert result.input_note == halve.describe()
    stored = json.loads((tmp_path / "run" / "config.json").read_text())
    sampler = stored["config"]["sampler"]
    assert sampler["image_height"] == 24 and sampler["crop_size"] == [32, 24]
    assert not sampler["height_from_scene"]  # consumed: a resume keeps 24
    assert stored["result"]["input_height"] == halve.describe()
    named = build_config(  # the recipe named again: the same height, a whole-run warm start
        sparse.path, tmp_path / "run", recipe="fast", stored=stored_config(tmp_path / "run"),
        resume=True, iterations=5,
        loss="ang+multi", arch="tiny", image_height=48, height_from_scene=True,
        crop_size=(40, 32), warmup_iterations=1, log_every=1, threads=1, lambda_depth=0.0,
    )  # fmt: skip
    assert named.losses.warm_iterations == 5
    resumed = train(named)
    assert resumed.image_size == (32, 24) and resumed.iteration == 5
    stored = stored_config(tmp_path / "run")
    again = build_config(sparse.path, tmp_path / "run", stored=stored, resume=True, iterations=6)
    assert train(again).iteration == 6
