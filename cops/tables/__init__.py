"""The paper's tables, regenerated from tracked runs.

``TableSpec`` (the ``table:`` block of a sweep spec) declares a layout; ``build_table`` lays a
sweep's cells and runs out as a ``Table``, which renders to Markdown, LaTeX, CSV or a frame::

    from cops.tables import build_table, load_table_spec

    table = build_table(load_table_spec(raw), sweep.cells(), sweep.results(), seeds=[0, 1, 2])
    print(table.to_markdown())
"""

from cops.tables.build import Block, Entry, Row, RunCounts, Table, build_table, metric_key
from cops.tables.spec import TableSpec, load_table_spec, metric_direction

__all__ = [
    "Block",
    "Entry",
    "Row",
    "RunCounts",
    "Table",
    "TableSpec",
    "build_table",
    "load_table_spec",
    "metric_direction",
    "metric_key",
]
