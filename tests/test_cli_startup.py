"""The CLI starts without torch or cv2: `reloc --help`, `--version` and every `CMD --help`."""

from __future__ import annotations

import subprocess
import sys

from reloc_cli.cli.app import COMMAND_MODULES

_PROBE = """
import sys
from typer.testing import CliRunner
from reloc_cli.cli.app import app
heavy = ("torch", "cv2")
for args in [a.split() for a in sys.argv[1:]]:
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, (args, result.output)
    loaded = [m for m in heavy if m in sys.modules]
    print(" ".join(args) + ": " + (",".join(loaded) or "-"))
"""


def test_help_and_version_import_neither_torch_nor_cv2() -> None:
    commands = [name.replace("_", "-") for name in COMMAND_MODULES]
    calls = ["--help", "--version", *(f"{c} --help" for c in commands)]
    out = subprocess.run(
        [sys.executable, "-c", _PROBE, *calls], capture_output=True, text=True, check=True
    ).stdout.splitlines()
    assert out == [f"{call}: -" for call in calls]
