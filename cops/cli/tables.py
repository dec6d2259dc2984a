"""``cops-sweep table | plot``: a sweep's table and plots, from its tracked runs.

Thin over ``cops.tables``: the spec's ``table:`` block lays the runs out; MLflow is read by
default, Optuna's trial user attrs with ``--source optuna`` (no tracking server needed).
Options fall back to ``COPS_STORAGE``, ``MLFLOW_TRACKING_URI`` and ``COPS_RUNS_DIR``.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from cops.cli._common import explain_missing_study, fail
from cops.cli._options import SweepArgs, sweep_command

if TYPE_CHECKING:
    from cops.sweep import Sweep

__all__ = ["register"]

FORMATS = ("markdown", "latex", "csv")

SourceOpt = Annotated[
    str,
    typer.Option("--source", help="Where the runs are read: mlflow, or optuna (no server)."),
]
LogOpt = Annotated[
    bool, typer.Option("--log", help="Also log the output on the study's parent MLflow run.")
]


_WHERE = ("profile", "storage", "tracking_uri", "runs_dir", "data_root", "sets")


def _load(args: SweepArgs, source: str) -> Sweep:
    # deferred: the sweep service's models and SQL helpers (~150 ms) stay out of --help.
    from cops.tables.sources import SOURCES

    if source not in SOURCES:
        fail(f"--source: unknown source {source!r}; expected one of {list(SOURCES)}")
    sweep = args.load(unfinished=False)
    if sweep.study() is None:
        explain_missing_study(sweep)  # not an empty table where the results are elsewhere
    return sweep


@sweep_command(*_WHERE)
def table(
    args: SweepArgs,
    fmt: Annotated[
        str, typer.Option("--format", "-f", help="markdown, latex or csv.")
    ] = "markdown",
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="Write to this file instead of stdout.")
    ] = None,
    source: SourceOpt = "mlflow",
    compare_paper: Annotated[
        bool, typer.Option("--compare-paper", help="Show the paper's value beside each of ours.")
    ] = False,
    log: LogOpt = False,
    per_seed: Annotated[
        bool,
        typer.Option("--per-seed", help="csv: each seed's value beside the mean (<col>_seed<s>)."),
    ] = False,
) -> None:
    """Render a sweep's table from its tracked runs, in the layout of its table: block."""
    # deferred: as in _load.
    from cops._util import write_atomic
    from cops.sweep.publish import publish_tables, sweep_table

    if fmt not in FORMATS:
        fail(f"--format: unknown format {fmt!r}; expected one of {list(FORMATS)}")
    if per_seed and fmt != "csv":
        fail("--per-seed: per-seed values go in the CSV; add --format csv")
    sweep = _load(args, source)
    result = sweep_table(sweep, source=source, compare_paper=compare_paper)
    text = result.render(fmt, per_seed=per_seed)
    if out is None:
        typer.echo(text, nl=False)
    else:
        write_atomic(out, text)
        typer.echo(f"wrote {out}", err=True)
    if log:
        done = publish_tables(sweep, table=result, plots=False)
        typer.echo(f"logged {len(done.files)} file(s) on run {done.parent_run_id}", err=True)


@sweep_command(*_WHERE)
def plot(
    args: SweepArgs,
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for the PNGs.")],
    source: SourceOpt = "mlflow",
    log: LogOpt = False,
) -> None:
    """Draw the plots of a sweep's table: block (metric vs swept key, per-condition bars)."""
    # deferred: as in _load.
    from cops.sweep.publish import log_on_parent, sweep_table
    from cops.tables.plots import plot_table

    sweep = _load(args, source)
    paths = plot_table(sweep_table(sweep, source=source), out)
    for path in paths:
        typer.echo(str(path))
    if log:
        typer.echo(f"logged {len(paths)} PNG(s) on run {log_on_parent(sweep, paths)}", err=True)


def register(app: typer.Typer) -> None:
    """Add ``table`` and ``plot`` to the ``cops-sweep`` app."""
    app.command("table")(table)
    app.command("plot")(plot)
