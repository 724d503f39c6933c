"""A checkpoint gone bad (issue 13), as `train --resume` and `localize` load it: NaN or
inf in it, another architecture's weights, and a crafted file that would run code.
The checks every case makes are in helpers/bad_input.py."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from helpers.bad_input import BAD_INPUT_BOX, invoke, one_line
from helpers.box_scene import BoxScene
from reloc_cli.model.networks import build_network

BOX_OPTIONS = BAD_INPUT_BOX  # the box fixture's room: the one `trained` was trained on


def _poison(run: Path, part: str) -> None:
    payload = torch.load(run / "checkpoint.pt", weights_only=True)
    if part == "weights":
        name = next(k for k, v in payload["model"].items() if v.is_floating_point())
        payload["model"][name] = torch.full_like(payload["model"][name], float("nan"))
    else:
        state = next(iter(payload["optimizer"]["state"].values()))
        state["exp_avg"] = torch.full_like(state["exp_avg"], float("inf"))
    torch.save(payload, run / "checkpoint.pt")


@pytest.mark.parametrize("part", ["weights", "optimiser state"])
@pytest.mark.parametrize("command", ["localize", "train --resume"])
def test_non_finite_checkpoint_is_refused_on_load(
    command: str, part: str, run_copy: Path, box: BoxScene, tmp_path: Path
) -> None:
    _poison(run_copy, part)
    if command == "localize":
        args = ["localize", "--scene", box.path, "--model", run_copy, "--out", tmp_path / "p.txt"]
    else:
        args = ["train", box.path, "--out", run_copy, "--resume", "--iterations", "6"]
    line = one_line(invoke(*args, "-q"), run_copy / "checkpoint.pt", "NaN or inf", part)
    assert "last good checkpoint" not in line
    assert not (tmp_path / "p.txt").exists()


@pytest.mark.parametrize("command", ["train --resume", "localize"])
def test_architecture_mismatch_is_one_short_line(
    command: str, run_copy: Path, box: BoxScene, tmp_path: Path
) -> None:
    payload = torch.load(run_copy / "checkpoint.pt", weights_only=True)
    payload["model"] = build_network("half").state_dict()  # the config still says tiny
    torch.save(payload, run_copy / "checkpoint.pt")
    if command == "localize":
        args = ["localize", "--scene", box.path, "--model", run_copy, "--out", tmp_path / "p.txt"]
    else:
        args = ["train", box.path, "--out", run_copy, "--resume", "--iterations", "6"]
    line = one_line(invoke(*args, "-q"), "checkpoint.pt", "another shape", "'tiny'")
    assert len(line) < 400, line


class _RunsCode:
    """Unpickling this would create ``marker``: what a crafted checkpoint would do."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple:
        return (Path.touch, (self.marker,))


def test_a_crafted_checkpoint_never_runs_code(box: BoxScene, tmp_path: Path) -> None:
    marker = tmp_path / "code-ran"
    crafted = tmp_path / "run" / "checkpoint.pt"
    crafted.parent.mkdir()
    torch.save({"format": "reloc-checkpoint", "payload": _RunsCode(marker)}, crafted)
    args = ["localize", "--scene", box.path, "--model", crafted.parent, "--out", tmp_path / "p.txt"]
    one_line(invoke(*args, "-q"), crafted, "not a readable checkpoint")
    assert not marker.exists()
