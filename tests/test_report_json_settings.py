"""`reloc report --format json` carries what produced each pose file: the method, the
solver's settings, and every loss term the model was trained with (weights and steps),
the triangulated warm start named as such."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from typer.testing import CliRunner

from helpers.report_world import OPTIONS, build_world
from reloc_cli.cli.app import app
from reloc_cli.localization.localize import LocalizeConfig, localize
from reloc_cli.training.config import TrainConfig


def test_json_lists_the_loss_terms_and_solver(tmp_path: Path) -> None:
    world = build_world(tmp_path)
    config = TrainConfig(
        scene_path=world.scene, out_dir=world.run, loss="ang+multi", arch="tiny",
        iterations=400, recipe="fast", precision="fp32", warm_iterations=100,
        lambda_tri=1e4, image_height=120,
    )  # fmt: skip
    model = dataclasses.replace(world.model, config=config.to_dict())
    poses = world.run / "poses-trained.txt"
    localize(
        LocalizeConfig(model=world.run, out=poses, scene=world.scene, solver_options=OPTIONS),
        model_loader=lambda path, device: model,
    )

    result = CliRunner().invoke(
        app, ["report", str(poses), "--scene", str(world.scene), "--format", "json"]
    )
    assert result.exit_code == 0, result.output
    (settings,) = json.loads(result.stdout)["runs"][0]["settings"]
    assert settings["method"] == "network"
    assert settings["solver_options"] == OPTIONS.to_dict()
    training = settings["training"]
    assert (training["recipe"], training["loss"], training["precision"]) == (
        "fast",
        "ang+multi",
        "fp32",
    )
    terms = {t["term"]: t for t in training["loss_terms"]}
    assert set(terms) == {"single", "multi", "tri"}
    assert terms["multi"]["weight"] == 60.0
    assert terms["tri"]["weight"] == 1e4
    assert "not in the paper" in terms["tri"]["what"]
    assert terms["tri"]["iterations"] == [0, 100]
