"""The Typer CLI: one thin module per command over the library."""
