"""The grouped training config: config.json and checkpoints written before the groups
(every option at the top level) still load, resume and localize."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
import torch

from helpers.box_scene import BoxScene
from reloc_cli.errors import ConfigError
from reloc_cli.localization.localize import LocalizeConfig, localize
from reloc_cli.training.checkpoint import stored_config
from reloc_cli.training.config import OPTION_GROUPS, TrainConfig, build_config, flat_options
from reloc_cli.training.loop import train

# A config as `reloc train` wrote it before the groups (TrainConfig.to_dict of that
# version, for --loss ang+multi --arch tiny ... --warm-iterations 4 --proxy-depth 2.5).
FLAT: dict[str, Any] = {
    "adam_betas": [0.9, 0.999], "adam_eps": 1e-08, "arch": "tiny", "batch_size": 1,
    "checkpoint_every": 6, "coarse_height": None, "coarse_until": 0.5, "crop_size": [32, 24],
    "crops_per_frame": 1, "device": "cpu", "grad_clip_norm": None, "image_height": 48,
    "init_depth": 3.0, "init_iterations": None, "iterations": 12, "keep_checkpoints": False,
    "lambda_multi": 60.0, "lambda_photo": 20.0, "lambda_tri": 1000.0, "log_every": 4,
    "loss": "ang+multi", "lr": 0.001, "lr_decay": 0.5, "lr_milestones": [0.3, 0.6, 0.7, 0.8, 0.9],
    "lr_schedule": "step", "max_minutes": None, "max_shift": 8, "memory_format": "auto",
    "minutes": None, "out_dir": "RUN", "output_scale": 1.0, "precision": "fp32",
    "proxy_depth": "2.5", "recipe": "paper", "rep_init_handling": "dsacpp", "resume": False,
    "scene_path": "SCENE", "seed": 0, "threads": 1, "val_every": 1000, "val_fold_at": None,
    "val_frames": 0, "warm_iterations": 4, "warmup_iterations": 0,
}  # fmt: skip


def test_the_flat_layout_reads_as_the_grouped_config() -> None:
    old = TrainConfig.from_dict(FLAT)
    assert old.model.arch == "tiny" and old.optim.lr == 1e-3 and old.run.device == "cpu"
    assert old.sampler.crop_size == (32, 24) and old.sampler.multi and not old.sampler.photo
    assert old.losses.proxy_depth == 2.5 and old.losses.warm_iterations == 4
    grouped = old.to_dict()
    assert set(grouped) == {"scene_path", "out_dir", "loss", "recipe", *set(OPTION_GROUPS.values())}
    assert grouped["model"] == {"arch": "tiny", "output_scale": 1.0}
    assert TrainConfig.from_dict(json.loads(old.to_json())) == old
    # the same options by flat name, whichever layout they were read from
    assert TrainConfig(Path("SCENE"), Path("RUN"), **{
        k: tuple(v) if isinstance(v, list) else v
        for k, v in FLAT.items() if k not in ("scene_path", "out_dir")
    }) == old  # fmt: skip
    expected = {**FLAT, "proxy_depth": 2.5}
    assert {k: flat_options(grouped)[k] for k in expected} == expected
    assert {"min_depth", "angle_eps"} <= set(flat_options(grouped))  # LossOptions' own, now kept
    with pytest.raises(ConfigError, match="unknown training options: bogus"):
        TrainConfig.from_dict({**FLAT, "bogus": 1})
    with pytest.raises(ConfigError, match=r"unknown training options: sampler\.bogus"):
        TrainConfig.from_dict({**grouped, "sampler": {**grouped["sampler"], "bogus": 1}})


def _write_flat(run: Path, flat: dict[str, Any]) -> None:
    """Turn a run folder into one written before the groups: its checkpoint's config and
    config.json in the flat layout."""
    file = run / "checkpoint.pt"
    payload = torch.load(file, map_location="cpu", weights_only=True)
    payload["config_json"] = json.dumps(flat, indent=2, sort_keys=True)
    torch.save(payload, file)
    stored = json.loads((run / "config.json").read_text())
    stored["config"] = flat
    (run / "config.json").write_text(json.dumps(stored, indent=2))


def test_an_old_run_folder_resumes_and_localizes(box: BoxScene, tmp_path: Path) -> None:
    run = tmp_path / "run"
    flat = {**FLAT, "scene_path": str(box.path), "out_dir": str(run), "iterations": 8}
    first = train(TrainConfig.from_dict(flat))
    assert first.iteration == 8
    _write_flat(run, flat)
    # --resume --iterations 12 on the old folder: its options, read from the flat layout
    stored = stored_config(run)
    resumed = train(build_config(box.path, run, stored=stored, resume=True, iterations=12))
    assert resumed.iteration == 12 and resumed.config.sampler.crop_size == (32, 24)
    assert json.loads((run / "config.json").read_text())["config"]["model"]["arch"] == "tiny"
    # localize an old run folder: the side file names its training and its loss terms
    _write_flat(run, {**flat, "iterations": 12})
    out = tmp_path / "poses.txt"
    localize(LocalizeConfig(model=run, out=out, scene=box.path, split="test", device="cpu"))
    training = json.loads((tmp_path / "poses.txt.json").read_text())["training"]
    assert training["loss"] == "ang+multi" and training["iterations"] == 12
    assert {t["term"]: t["iterations"] for t in training["loss_terms"]} == {
        "single": [0, 12], "multi": [0, 12], "tri": [0, 4],
    }  # fmt: skip
