"""Bad input to `reloc localize` (issue 13): an --out that is one of its own inputs.
The checks every case makes are in helpers/bad_input.py."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from helpers.bad_input import BAD_INPUT_BOX, digest, invoke, one_line
from helpers.box_scene import BoxScene

BOX_OPTIONS = BAD_INPUT_BOX  # the box fixture's room: the one `trained` was trained on


LOCALIZE_OUT_CASES = ["the scene file", "the checkpoint", "a query image", "the side file"]


@pytest.mark.parametrize("case", LOCALIZE_OUT_CASES)
def test_localize_never_writes_over_an_input(
    case: str, box: BoxScene, trained: Path, tmp_path: Path
) -> None:
    image = next(Path(f.image_path) for f in box.scene.frames if f.split == "test")
    scene = box.path
    if case == "the side file":  # --out X writes X and X.json: here X.json is the scene
        scene = Path(shutil.copyfile(box.path, tmp_path / "scene.json"))
    out = {
        "the scene file": box.path,
        "the checkpoint": trained / "checkpoint.pt",
        "a query image": image,
        "the side file": tmp_path / "scene",
    }[case]
    if case == "a query image":
        args = ["localize", image, "--focal", "60", "--model", trained, "--out", out]
    else:
        args = ["localize", "--scene", scene, "--model", trained, "--out", out]
    before = {p: digest(p) for p in (box.path, trained, image, tmp_path)}
    one_line(invoke(*args, "--overwrite", "-q"), "this command reads")
    assert {p: digest(p) for p in (box.path, trained, image, tmp_path)} == before
