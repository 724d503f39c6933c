"""benchmarks/scoring.py's score_test_split: localize a split and score it."""

from __future__ import annotations

import importlib.util
import math
import sys
from collections.abc import Callable
from pathlib import Path

from helpers.box_scene import BoxScene
from reloc_cli.localization.pose_file import read_pose_file
from reloc_cli.training.config import TrainConfig
from reloc_cli.training.loop import train

_SCORING = Path(__file__).resolve().parents[1] / "benchmarks" / "scoring.py"
_spec = importlib.util.spec_from_file_location("benchmark_scoring", _SCORING)
assert _spec is not None and _spec.loader is not None
_module = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = _module  # its dataclass looks itself up there
_spec.loader.exec_module(_module)
score_test_split = _module.score_test_split


def test_scores_every_kth_test_frame(box_scenes: Callable[..., BoxScene], tmp_path: Path) -> None:
    box = box_scenes(width=48, height=40, test_frames=3)
    run = tmp_path / "run"
    config = TrainConfig(
        scene_path=box.path, out_dir=run, loss="ang", arch="tiny", iterations=1,
        image_height=40, device="cpu", threads=1, log_every=1, checkpoint_every=1,
    )  # fmt: skip
    train(config)
    score = score_test_split(run, box.path, tmp_path / "poses.txt", every=2)
    assert score.test_frames == 2  # frames 0 and 2 of 3
    assert len(read_pose_file(tmp_path / "poses.txt")) == 2
    assert 0.0 <= score.within_5_pct <= 100.0
    assert math.isnan(score.median_coord_m)  # the box scene has no depth files
