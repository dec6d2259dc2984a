"""A sweep's table end to end: read its runs, build it, write it, log it on the parent run.

``sweep_table(sweep)`` is ``Sweep.table()``; ``publish_tables(sweep)`` is what ``cops-sweep run``
calls when a sweep finishes: it writes ``<name>.md``, ``.tex``, ``.csv`` and the spec's PNGs into
``<runs dir>/tables/<study>/`` and logs them under ``tables/`` on the study's parent MLflow run.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cops.config import ConfigError
from cops.sweep import schema
from cops.sweep.spec import DEFAULT_PROFILE
from cops.tables.build import Table, build_table
from cops.tables.sources import SOURCES, read_mlflow_runs, read_optuna_runs
from cops.tables.spec import TableSpec, load_table_spec

if TYPE_CHECKING:
    import pandas as pd

    from cops.sweep import Sweep

__all__ = [
    "Published",
    "check_table",
    "log_on_parent",
    "publish_tables",
    "read_sweep_runs",
    "sweep_table",
    "table_spec",
    "write_atomic",
]


def table_spec(sweep: Sweep) -> TableSpec:
    """The sweep spec's ``table:`` block, validated (ConfigError naming the field)."""
    if sweep.spec.table is None:
        raise ConfigError(f"{sweep.source}: table: the spec has no table: block to render")
    spec = load_table_spec(sweep.spec.table, source=f"{sweep.source}: table")
    profile = sweep.spec.profiles[sweep.profile]
    if sweep.profile != DEFAULT_PROFILE and spec.caption:
        # The caption describes the paper's setting; say what this profile really trained.
        what = profile.description.rstrip(".") or "not the paper's setting"
        spec = spec.model_copy(update={"caption": f"{spec.caption} [{sweep.profile}: {what}.]"})
    return spec


def check_table(sweep: Sweep) -> Table:
    """Validate the sweep's ``table:`` block against its cells, reading no runs.

    For ``cops-sweep validate``: a bad field, a cell that matches no column group, two cells on
    one row, or a baseline that matches no cell raise ``ConfigError`` naming the field.
    """
    return build_table(table_spec(sweep), sweep.cells(), None, seeds=sweep.seeds)


def read_sweep_runs(sweep: Sweep, *, source: str = "mlflow") -> pd.DataFrame:
    """The sweep's results frame from its MLflow store (default) or its Optuna storage.

    Reading never creates a store: a SQLite file that does not exist is an error.
    """
    if source not in SOURCES:
        raise ConfigError(f"--source: unknown source {source!r}; expected one of {list(SOURCES)}")
    url = sweep.tracking_uri if source == "mlflow" else sweep.storage_url
    cells = sweep.cells()
    if source == "mlflow":
        return read_mlflow_runs(url, sweep.name, cells=cells)
    return read_optuna_runs(url, sweep.name, cells=cells)


def sweep_table(sweep: Sweep, *, source: str = "mlflow", compare_paper: bool = False) -> Table:
    """The sweep's table under its current spec (``Sweep.table()``)."""
    spec = table_spec(sweep)
    runs = read_sweep_runs(sweep, source=source)
    return build_table(spec, sweep.cells(), runs, seeds=sweep.seeds, compare_paper=compare_paper)


@dataclass
class Published:
    """What ``publish_tables`` wrote and logged."""

    table: Table
    files: list[Path] = field(default_factory=list)
    parent_run_id: str | None = None
    skipped_plots: str | None = None  # why no PNG was drawn, when none was


def write_atomic(path: Path, data: str | bytes) -> None:
    """Write ``path`` through a temporary file in its folder: never half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _parent_run(client: Any, study: str) -> str | None:
    experiment = client.get_experiment_by_name(study)
    if experiment is None:
        return None
    runs = client.search_runs(
        [experiment.experiment_id],
        filter_string=f"tags.`{schema.TAG_ROLE}` = 'study'",
        max_results=1,
        order_by=["attributes.start_time ASC"],
    )
    return str(runs[0].info.run_id) if runs else None


def publish_tables(
    sweep: Sweep,
    *,
    table: Table | None = None,
    out_dir: str | Path | None = None,
    source: str = "mlflow",
    plots: bool = True,
    log: bool = True,
) -> Published:
    """Write the sweep's table (Markdown, LaTeX, CSV) and PNGs; log them on the parent run.

    Args:
        sweep: a loaded ``cops.sweep.Sweep``.
        table: the table to publish; None = ``sweep_table(sweep, source=source)``.
        out_dir: where the files go; None = ``<sweep.runs_dir>/tables/<study>``.
        plots: draw the spec's plots (skipped, with the reason, while no run is complete).
        log: log the files as artifacts under ``tables/`` on the study's parent MLflow run.

    Raises:
        ConfigError: a bad table spec, or ``log`` without a parent run in the tracking store.
    """
    from cops.tables.plots import plot_table

    table = table or sweep_table(sweep, source=source)
    out = Path(out_dir) if out_dir is not None else Path(sweep.runs_dir) / "tables" / sweep.name
    published = Published(table=table)
    stem = sweep.spec.name
    for suffix, text in (
        ("md", table.to_markdown()),
        ("tex", table.to_latex()),
        ("csv", table.to_csv()),
    ):
        path = out / f"{stem}.{suffix}"
        write_atomic(path, text)
        published.files.append(path)
    if plots and table.counts.complete:
        published.files += plot_table(table, out)
    elif plots:
        published.skipped_plots = "no run is complete yet"
    if log:
        published.parent_run_id = log_on_parent(sweep, published.files)
    return published


def log_on_parent(sweep: Sweep, files: list[Path]) -> str:
    """Log ``files`` under ``tables/`` on the study's parent MLflow run; returns its id."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=sweep.tracking_uri)
    parent = _parent_run(client, sweep.name)
    if parent is None:
        raise ConfigError(
            f"--tracking-uri: study {sweep.name!r} has no parent run in the tracking store; "
            "run the sweep first"
        )
    for path in files:
        client.log_artifact(parent, str(path), artifact_path="tables")
    return parent
