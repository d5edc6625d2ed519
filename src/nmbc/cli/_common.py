"""Helpers shared by the CLI commands: consoles and JSON output."""

from __future__ import annotations

from typing import Any

from rich.console import Console

from nmbc._json import dumps

__all__ = ["console", "dumps", "err_console", "print_json"]

console = Console()
err_console = Console(stderr=True)


def print_json(payload: Any) -> None:
    """Print JSON to stdout with no rich markup, so it can be piped."""
    print(dumps(payload))
