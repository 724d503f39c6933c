"""A checkpoint gone bad (issues 13, 35), as `train --resume` and `localize` load it: NaN
or inf in it, another architecture's weights, crafted numbers in it, and a crafted file
that would run code.
The checks every case makes are in helpers/bad_input.py."""

from __future__ import annotations

import pickle
import warnings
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


def _set(payload: dict, key: str, value: object) -> None:
    parts = key.split(".")
    for part in parts[:-1]:
        payload = payload[part]
    payload[parts[-1]] = value


CRAFTED_NUMBER_CASES = {
    # name: (field, value, what the line says)
    "image height 0": ("meta.image_height", 0, "meta.image_height is 0"),
    "image height -8": ("meta.image_height", -8, "meta.image_height is -8"),
    "image height not a multiple of 8": ("meta.image_height", 45, "meta.image_height is 45"),
    "image width 0": ("meta.image_width", 0, "meta.image_width is 0"),
    "an offset of NaN": ("meta.output_offset", [float("nan"), 0.0, 0.0], "meta.output_offset"),
    "an unknown architecture": ("meta.arch", "huge", "meta.arch is 'huge'"),
    "iteration -5": ("iteration", -5, "iteration is -5"),
    "iteration as text": ("iteration", "5", "iteration is '5'"),
    "world size 0": ("world_size", 0, "world_size is 0"),
    "training seconds NaN": ("progress.train_seconds", float("nan"), "progress.train_seconds"),
}  # fmt: skip


@pytest.mark.parametrize("case", list(CRAFTED_NUMBER_CASES))
@pytest.mark.parametrize("command", ["localize", "train --resume"])
def test_crafted_numbers_in_a_checkpoint_are_refused_on_load(
    command: str, case: str, run_copy: Path, box: BoxScene, tmp_path: Path
) -> None:
    """Validated on load (issue 35, item 11): before, meta.image_height 0 was a cv2
    traceback in localize, iteration -5 a ZeroDivisionError in train --resume."""
    key, value, needle = CRAFTED_NUMBER_CASES[case]
    payload = torch.load(run_copy / "checkpoint.pt", weights_only=True)
    _set(payload, key, value)
    torch.save(payload, run_copy / "checkpoint.pt")
    if command == "localize":
        args = ["localize", "--scene", box.path, "--model", run_copy, "--out", tmp_path / "p.txt"]
    else:
        args = ["train", box.path, "--out", run_copy, "--resume", "--iterations", "6"]
    one_line(invoke(*args, "-q"), run_copy / "checkpoint.pt", needle, "not written by")
    assert not (tmp_path / "p.txt").exists()


def test_a_plain_pickle_is_one_line_and_no_warning(box: BoxScene, tmp_path: Path) -> None:
    """A crafted pickle that is not torch's zip format: torch warned twice ("Detected
    pickle protocol 4 ...") before the error; now the one line only, and no code ran."""
    marker = tmp_path / "code-ran"
    crafted = tmp_path / "run" / "checkpoint.pt"
    crafted.parent.mkdir()
    crafted.write_bytes(pickle.dumps(_RunsCode(marker), protocol=4))
    args = ["localize", "--scene", box.path, "--model", crafted.parent, "--out", tmp_path / "p.txt"]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = invoke(*args, "-q")
    one_line(result, crafted, "not a readable checkpoint")
    assert [str(w.message) for w in caught] == []
    assert not marker.exists()
