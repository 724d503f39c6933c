"""`reloc synth`'s output folder (issue 35, item 15): rendered under a temporary name made
by ``tempfile.mkdtemp`` (mode 0700) and renamed into place, it gets the mode ``mkdir``
would give (0777 less the umask), or the mode of the folder it replaces. (Its other
bad inputs and faults are in test_synth.py and test_bad_input_outputs.py.)"""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from helpers.bad_input import invoke

SMALL = ("--frames", "2", "--train-sequences", "1", "--test-sequences", "1", "--width", "64",
         "--height", "48", "-q")  # fmt: skip


@pytest.fixture
def umask() -> object:
    """``set(mask)``: the process umask for the test, put back after it."""
    previous = os.umask(0o022)
    os.umask(previous)
    yield os.umask
    os.umask(previous)


@pytest.mark.parametrize("mask", [0o022, 0o027, 0o002])
def test_synth_folder_gets_the_umask_mode(mask: int, umask, tmp_path: Path) -> None:
    umask(mask)
    out = tmp_path / "room"
    result = invoke("synth", out, *SMALL)
    assert result.exit_code == 0, result.output
    assert stat.S_IMODE(out.stat().st_mode) == 0o777 & ~mask
    assert stat.S_IMODE((out / "seq-01").stat().st_mode) == 0o777 & ~mask


def test_synth_overwrite_keeps_the_folder_mode(umask, tmp_path: Path) -> None:
    umask(0o022)
    out = tmp_path / "room"
    assert invoke("synth", out, *SMALL).exit_code == 0
    out.chmod(0o750)
    result = invoke("synth", out, *SMALL, "--overwrite")
    assert result.exit_code == 0, result.output
    assert stat.S_IMODE(out.stat().st_mode) == 0o750
