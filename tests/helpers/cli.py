"""Checks of a command's output through CliRunner, shared by the CLI tests."""

from __future__ import annotations

from typing import Any

TINY = ("--arch", "tiny", "--image-height", "48", "--device", "cpu", "--threads", "1", "-q")
"""`reloc train`'s options for a tiny CPU run on the box room (its images are 48 px high)."""


def one_error_line(result: Any) -> str:
    """The only stderr line of a command that failed with exit code 1, and no traceback."""
    assert result.exit_code == 1, result.output
    assert "Traceback" not in result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    return lines[0]
