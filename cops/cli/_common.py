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


#: Exceptions that mean "bad input" (module, class); each becomes one line and exit code 2.
_USER_ERRORS: tuple[tuple[str, str], ...] = (
    ("cops.config", "ConfigError"),
    ("cops.data.errors", "DataError"),
    ("cops.sweep.spec", "SpecError"),
)


def _is_user_error(exc: BaseException) -> bool:
    if isinstance(exc, UsageError):
        return True
    # Only modules that were imported can have raised their errors; looking them up in
    # sys.modules keeps `--help` from importing torch through cops.data.
    for module_name, class_name in _USER_ERRORS:
        module = sys.modules.get(module_name)
        if module is not None and isinstance(exc, getattr(module, class_name)):
            return True
    return False


def run(app: typer.Typer) -> None:
    """Run ``app``; bad input (``ConfigError``, ``DataError``, ``SpecError``, ``UsageError``)
    becomes ``error: <one line>`` on stderr and exit code 2."""
    try:
        app()  # standalone: click prints its own usage errors and exits 2
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        sys.exit(130)
    except Exception as exc:
        if not _is_user_error(exc):
            raise
        typer.echo(f"error: {exc}", err=True)
        sys.exit(2)
