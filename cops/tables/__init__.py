"""The paper's tables, regenerated from tracked runs.

``TableSpec`` (the ``table:`` block of a sweep spec) declares a layout; ``build_table`` lays a
sweep's cells and runs out as a ``Table``, which renders to Markdown, LaTeX, CSV or a frame;
``plot_table`` draws the spec's PNGs; ``publish_tables`` does it all for a ``Sweep`` and logs
the files on its parent MLflow run::

    from cops.sweep import Sweep
    from cops.tables import build_table, read_mlflow_runs, table_spec

    sweep = Sweep.load("sweeps/ablation_contr.yaml", profile="synthetic")
    runs = read_mlflow_runs(sweep.tracking_uri, sweep.name, cells=sweep.cells())
    table = build_table(table_spec(sweep), sweep.cells(), runs, seeds=sweep.seeds)
    print(table.to_markdown())

Importing this package is light: pandas, scipy, matplotlib and MLflow load on use.
"""

from cops.tables.build import Block, Entry, Row, RunCounts, Table, build_table, metric_key
from cops.tables.plots import plot_table
from cops.tables.publish import (
    Published,
    check_table,
    publish_tables,
    read_sweep_runs,
    sweep_table,
    table_spec,
)
from cops.tables.sources import read_mlflow_runs, read_optuna_runs
from cops.tables.spec import TableSpec, load_table_spec, metric_direction

__all__ = [
    "Block",
    "Entry",
    "Published",
    "Row",
    "RunCounts",
    "Table",
    "TableSpec",
    "build_table",
    "check_table",
    "load_table_spec",
    "metric_direction",
    "metric_key",
    "plot_table",
    "publish_tables",
    "read_mlflow_runs",
    "read_optuna_runs",
    "read_sweep_runs",
    "sweep_table",
    "table_spec",
]
