"""PNG plots of a ``Table``, as its spec's ``plots:`` declare (matplotlib, Agg, no pyplot).

* ``line``: a metric against a swept config key (RMSE vs n, vs alpha) over the cells matching
  ``where``, one line per column group, seed std as error bars, reference cells (L_base) as
  dashed horizontal lines;
* ``bars``: one panel per block, metric and condition; the rows along x, one bar per group
  (thermal vs RGB), seed std as error bars.

A table whose spec declares no plots gets one ``bars`` plot of its first metric.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cops.errors import ConfigError
from cops.tables.build import Entry, Row, Table, _matches
from cops.tables.spec import NO_GROUP, MetricColumn, PlotSpec

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["plot_table"]

_COLOURS = ("#d62728", "#1f77b4", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b")


def _line_condition(table: Table) -> str:
    """The condition a line plot shows: the pooled ``all`` when the table has it."""
    names = [c.value for c in table.spec.condition_values]
    return "all" if "all" in names else names[0]


def _label(metric: MetricColumn, unit: str | None) -> str:
    title = metric.title_text.text
    return f"{title} ({unit})" if unit else title


def _errorbar(entry: Entry) -> float:
    return entry.std if entry.std is not None else 0.0


def _metrics(table: Table, plot: PlotSpec) -> list[MetricColumn]:
    names = plot.metrics or tuple(m.metric for m in table.metrics)
    return [m for m in table.metrics if m.metric in names]


def _plot_line(table: Table, plot: PlotSpec) -> Figure:
    from matplotlib.figure import Figure

    assert plot.x is not None
    condition = _line_condition(table)
    metrics = _metrics(table, plot)
    fig = Figure(figsize=(4.2 * len(metrics), 3.4 * len(table.blocks)), layout="constrained")
    axes = fig.subplots(len(table.blocks), len(metrics), squeeze=False)
    plotted = 0
    for b, block in enumerate(table.blocks):
        rows = [r for r in block.rows if r.condition.value == condition]
        for m, metric in enumerate(metrics):
            ax: Axes = axes[b][m]
            for g, group in enumerate(table.groups):
                gid = group.id if group is not None else NO_GROUP
                points: list[tuple[float, Entry]] = []
                for row in rows:
                    cell = row.cells.get(gid)
                    entry = row.entries.get((gid, metric.metric))
                    if cell is None or entry is None or entry.mean is None:
                        continue
                    x = cell.config.get(plot.x)
                    if _matches(cell.config, plot.where) and isinstance(x, int | float):
                        points.append((float(x), entry))
                points.sort(key=lambda p: p[0])
                if points:
                    colour = _COLOURS[g % len(_COLOURS)]
                    label = group.text.text if group is not None else _series(table)
                    ax.errorbar(
                        [p[0] for p in points],
                        [p[1].mean or 0.0 for p in points],  # means are set: filtered above
                        yerr=[_errorbar(p[1]) for p in points],
                        marker="o",
                        capsize=4,
                        color=colour,
                        label=label,
                    )
                    plotted += len(points)
                for r, ref in enumerate(plot.references):
                    entry = _reference(rows, gid, metric, ref.where)
                    if entry is None or entry.mean is None:
                        continue
                    ax.axhline(
                        entry.mean,
                        linestyle=("--", ":", "-.")[r % 3],
                        color="0.35",
                        linewidth=1.2,
                        label=ref.label + (f" ({group.text.text})" if group is not None else ""),
                    )
            ax.set_xlabel(plot.x_label or plot.x)
            ax.set_ylabel(_label(metric, block.units.get(metric.metric)))
            if plot.log_x:
                ax.set_xscale("log")
            title = f"{metric.title_text.text} vs {plot.x.rsplit('.', 1)[-1]}"
            ax.set_title(f"{block.label.text}: {title}" if block.label is not None else title)
            ax.grid(alpha=0.3)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=8)
    if not plotted:
        raise ConfigError(
            f"table.plots: {plot.stem!r}: no cell with results matches where {plot.where} "
            f"and has a number at {plot.x}"
        )
    _caption(fig, table)
    return fig


def _reference(rows: Sequence[Row], group: str, metric: MetricColumn, where: Any) -> Entry | None:
    for row in rows:
        cell = row.cells.get(group)
        if cell is not None and _matches(cell.config, where):
            return row.entries.get((group, metric.metric))
    return None


def _row_name(table: Table, row: Row) -> str:
    """A bar's tick label: the cell's label without groups (check marks alone say nothing),
    else the row's key texts (the method)."""
    if not table.spec.groups:
        return next(iter(row.cells.values())).label
    keys = row.keys[:-1] if table.spec.conditions is not None else row.keys
    return " ".join(k.text for k in keys if k.text)


def _plot_bars(table: Table, plot: PlotSpec) -> Figure:
    from matplotlib.figure import Figure

    metrics = _metrics(table, plot)
    conditions = table.spec.condition_values
    panels = [(b, m, c) for b in table.blocks for m in metrics for c in conditions]
    n_cols = min(2, len(panels))  # wrap: a wide benchmark stays readable
    n_rows = -(-len(panels) // n_cols)
    n_keys = max((len({r.raw for r in b.rows}) for b in table.blocks), default=1)
    width = max(4.5, 0.4 * n_keys * max(1, len(table.groups)) + 1.5)
    fig = Figure(figsize=(width * n_cols, 3.4 * n_rows), layout="constrained")
    axes = fig.subplots(n_rows, n_cols, squeeze=False).ravel()
    for spare in axes[len(panels) :]:
        spare.set_visible(False)
    plotted = 0
    for k, (block, metric, condition) in enumerate(panels):
        ax: Axes = axes[k]
        rows = [r for r in block.rows if r.condition.value == condition.value]
        names = [_row_name(table, r) for r in rows]
        step = 0.8 / max(1, len(table.groups))
        for g, group in enumerate(table.groups):
            gid = group.id if group is not None else NO_GROUP
            xs, ys, errs = [], [], []
            for i, row in enumerate(rows):
                entry = row.entries.get((gid, metric.metric))
                if entry is None or entry.mean is None:
                    continue
                xs.append(i - 0.4 + step * (g + 0.5))
                ys.append(entry.mean)
                errs.append(_errorbar(entry))
            if xs:
                ax.bar(
                    xs,
                    ys,
                    width=step * 0.9,
                    yerr=errs,
                    capsize=3,
                    color=_COLOURS[g % len(_COLOURS)],
                    label=group.text.text if group is not None else None,
                )
                plotted += len(xs)
        ax.set_xticks(range(len(rows)), names, rotation=30, ha="right", fontsize=8)
        ax.set_ylabel(_label(metric, block.units.get(metric.metric)))
        parts = [block.label.text] if block.label is not None else []
        parts += [condition.text.text] if table.spec.conditions is not None else []
        parts += [metric.title_text.text] if len(metrics) > 1 or not parts else []
        ax.set_title(" / ".join(parts))
        ax.grid(axis="y", alpha=0.3)
        if k == 0 and table.spec.groups and ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    if not plotted:
        raise ConfigError(f"table.plots: {plot.stem!r}: the table has no results to plot yet")
    _caption(fig, table)
    return fig


def _series(table: Table) -> str:
    """The legend of a line without a column group: a mean only when there are seeds."""
    seeds = len(table.seeds)
    return f"mean over {seeds} seeds" if seeds > 1 else "one seed"


def _caption(fig: Figure, table: Table) -> None:
    seeds = len(table.seeds)
    note = f"error bars: std over {seeds} seeds" if seeds > 1 else "one seed per cell"
    fig.suptitle(f"test split; {note}", fontsize=8, color="0.4")


def plot_table(table: Table, out_dir: str | Path) -> list[Path]:
    """Write the table's PNGs into ``out_dir`` (created); returns their paths in spec order.

    Raises:
        ConfigError: a plot has nothing to show (no results yet, or ``where`` matches no cell
            with a numeric ``x``).
    """
    plots = table.spec.plots or (PlotSpec(kind="bars", metrics=(table.metrics[0].metric,)),)
    stems = [p.stem for p in plots]
    dup = next((s for s in stems if stems.count(s) > 1), None)
    if dup is not None:
        raise ConfigError(f"table.plots: two plots are named {dup!r}; give one a name:")
    # Every figure is drawn before any file is written: a plot that fails leaves nothing behind.
    figures = [_plot_line(table, p) if p.kind == "line" else _plot_bars(table, p) for p in plots]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for plot, fig in zip(plots, figures, strict=True):
        path = out / f"{plot.stem}.png"
        fig.savefig(path, dpi=120)
        paths.append(path)
    return paths
