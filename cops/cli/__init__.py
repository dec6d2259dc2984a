"""``cops-sweep``: the command line.

Commands are thin (a few lines over library calls); imports that load torch, OpenCV or the
sweep service happen inside each command so that ``--help`` is instant. Bad input exits 2
with one line naming the field or file. Each sub-module registers its commands on ``app``
through ``register(app)``.
"""

from __future__ import annotations

from typing import Annotated

import typer

from cops.cli import _common, data, models, sweep, tables, train

__all__ = ["app", "main"]

app = typer.Typer(
    name="cops-sweep",
    help="All-day depth completion (COPS): data, training, sweeps and the paper's tables.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode="markdown",
)


@app.callback()
def _root(
    log_level: Annotated[
        str | None,
        typer.Option(
            "--log-level",
            envvar="COPS_LOG_LEVEL",
            help="debug, info, warning or error (default info); workers inherit it.",
            show_default=False,
        ),
    ] = None,
) -> None:
    """All-day depth completion (COPS): data, training, sweeps and the paper's tables."""
    _common.setup_logging(log_level)


@app.command("version")
def version() -> None:
    """Print the installed cops version."""
    from importlib.metadata import version as installed

    typer.echo(installed("cops"))


for _module in (train, sweep, tables, data, models):
    _module.register(app)


def main() -> None:
    """Console-script entry point: runs the app, turning known errors into one-line exits."""
    _common.run(app)
