"""``cops-sweep``: the command line.

Commands are thin (a few lines over library calls); heavy imports happen inside each command
so that ``--help`` is instant. Usage errors exit 2 with one line naming the field or file.
Each sub-module registers its commands on ``app`` through ``register(app)``.
"""

from __future__ import annotations

import typer

from cops.cli import _common

__all__ = ["app", "main"]

app = typer.Typer(
    name="cops-sweep",
    help="All-day depth completion (COPS): data, training, sweeps and the paper's tables.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _root() -> None:
    """All-day depth completion (COPS): data, training, sweeps and the paper's tables."""


@app.command("version")
def version() -> None:
    """Print the installed cops version."""
    import cops

    typer.echo(cops.__version__)


def _register_all() -> None:
    # One line per command module; each keeps its own imports lazy.
    from cops.cli import data, sweep, tables, train

    modules: list[object] = [train, sweep, tables, data]
    for module in modules:
        module.register(app)  # type: ignore[attr-defined]


_register_all()


def main() -> None:
    """Console-script entry point: runs the app, turning known errors into one-line exits."""
    _common.run(app)
