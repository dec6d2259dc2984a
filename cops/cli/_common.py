"""Shared CLI plumbing: one-line errors with exit code 2, consoles, masking of secrets."""

from __future__ import annotations

import sys
from typing import NoReturn

import typer

__all__ = ["UsageError", "fail", "run"]


class UsageError(Exception):
    """Bad input from the user (a spec, a config, a dataset file, a URL): exit code 2."""


def fail(message: str, code: int = 2) -> NoReturn:
    """Print ``error: message`` on stderr as one line and exit with ``code``."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def run(app: typer.Typer) -> None:
    """Run ``app``; ``ConfigError``/``UsageError``/``DataError`` become one line and exit 2."""
    from cops.config import ConfigError

    known: tuple[type[BaseException], ...] = (ConfigError, UsageError)
    try:
        from cops.data.errors import DataError

        known = (*known, DataError)
    except ImportError:  # pragma: no cover - the data layer always ships it
        pass
    try:
        app()  # standalone: click prints its own usage errors and exits 2
    except known as exc:
        typer.echo(f"error: {exc}", err=True)
        sys.exit(2)
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        sys.exit(130)
