"""`reloc report` (placeholder until its issue lands)."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    @app.command("report", help="Not implemented yet.")
    def _cmd() -> None:
        raise typer.Exit(code=2)
