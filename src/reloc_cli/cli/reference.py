"""Generate docs/cli.md from the Typer app, so the reference cannot drift.

Run ``python -m reloc_cli.cli.reference > docs/cli.md``; a test checks the file
matches.
"""

from __future__ import annotations

from typing import Any

import typer.main

from reloc_cli.cli.app import app


def _param_line(param: Any) -> str:
    # typer vendors click; duck-type its Parameter/Argument rather than import it
    if param.param_type_name == "argument":
        # typer's TyperArgument has no click human_readable_name: use its metavar
        name = getattr(param, "human_readable_name", None) or param.metavar or param.name
        return f"- `{name}` (argument{', required' if param.required else ''})"
    opts = ", ".join(f"`{o}`" for o in [*param.opts, *param.secondary_opts])
    help_text = " ".join((getattr(param, "help", None) or "").split())
    default = param.default
    shown = ""
    if (
        getattr(param, "show_default", True)
        and default not in (None, (), False)
        and not callable(default)
    ):
        shown = f" Default: `{default}`."
    return f"- {opts}: {help_text}{shown}".rstrip()


def cli_reference_markdown() -> str:
    root = typer.main.get_command(app)
    lines = [
        "# CLI reference",
        "",
        "Generated from the Typer app by `python -m reloc_cli.cli.reference`; "
        "`tests/test_cli_reference.py` checks it is current.",
        "",
    ]
    for name, cmd in root.commands.items():
        lines += [f"## `reloc {name}`", ""]
        help_text = (cmd.help or "").strip()
        if help_text:
            lines += [help_text, ""]
        params = [p for p in cmd.params if p.name != "help"]
        if params:
            lines += [_param_line(p) for p in params]
            lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    print(cli_reference_markdown(), end="")
