"""Options declared once: each field of a group is one flag, its help, default and check."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pytest
import typer
from typer.testing import CliRunner

from reloc_cli.cli.app import app
from reloc_cli.cli.fields import with_options
from reloc_cli.errors import ConfigError
from reloc_cli.grid import OUTPUT_STRIDE
from reloc_cli.options import at_least, flags, option, option_fields, positive, settle
from reloc_cli.training.config import GROUPS, TrainConfig
from reloc_cli.training.options import SamplerOptions


@dataclasses.dataclass(frozen=True)
class Knobs:
    """A group written for this test: what adding an option takes."""

    width: int = option(4, "How wide.", check=at_least(2))
    name: str = option("a", "What to call it.", flag="--called")
    secret: float = option(0.5, "Config files only.", check=positive, cli=False)

    def __post_init__(self) -> None:
        settle(self)


def _command() -> tuple[typer.Typer, list[dict[str, Any]]]:
    seen: list[dict[str, Any]] = []
    demo = typer.Typer()

    @demo.command()
    @with_options((Knobs, "Knobs"))
    def run(tag: str, options: dict[str, Any]) -> None:
        seen.append({"tag": tag, **options})
        Knobs(**options)

    return demo, seen


def test_a_field_is_a_flag_with_its_help_and_check() -> None:
    demo, seen = _command()
    runner = CliRunner()
    helped = runner.invoke(demo, ["--help"])
    assert "--width" in helped.output and "How wide." in helped.output
    assert "--called" in helped.output and "--secret" not in helped.output
    assert runner.invoke(demo, ["x", "--width", "3", "--called", "b"]).exit_code == 0
    assert runner.invoke(demo, ["y"]).exit_code == 0
    assert seen == [{"tag": "x", "width": 3, "name": "b"}, {"tag": "y"}]  # only what was given
    with pytest.raises(ConfigError, match=r"--width must be at least 2, got 1"):
        Knobs(width=1)
    with pytest.raises(ConfigError, match=r"^secret must be"):
        dataclasses.replace(Knobs(), secret="x")  # not a CLI option: named by its config key


def test_every_train_option_is_a_flag_of_train() -> None:
    helped = CliRunner().invoke(app, ["train", "--help"], terminal_width=200).output
    for cls in GROUPS.values():
        for f, spec in option_fields(cls):
            assert spec.help, f.name
            if spec.cli:
                assert flags(f, spec).split("/")[0] in helped, f.name


def test_options_from_text_are_coerced_and_checked_by_their_group() -> None:
    c = TrainConfig(Path("s.h5"), Path("o"), crop_size="160x120", proxy_depth="2.5")
    assert c.sampler.crop_size == (160, 120) and c.losses.proxy_depth == 2.5
    assert TrainConfig.from_dict(c.to_dict()) == c
    with pytest.raises(ConfigError, match="--crop-size must look like 160x120"):
        TrainConfig(Path("s.h5"), Path("o"), crop_size="160")
    with pytest.raises(ConfigError, match="--crops-per-frame needs --crop-size"):
        SamplerOptions(crops_per_frame=2)
    with pytest.raises(ConfigError, match="--seed must be >= 0, got -1"):
        TrainConfig(Path("s.h5"), Path("o"), seed=-1)


def test_the_photometric_stride_default_is_the_output_grid() -> None:
    assert SamplerOptions().photo_stride == OUTPUT_STRIDE
