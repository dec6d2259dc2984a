"""``build_table``: a sweep's cells and runs laid out by a ``TableSpec``, as a ``Table``.

Pure: it reads a results frame (one row per run, ``cops.sweep.schema``) and returns data; the
renderers (``render.py``) turn that into Markdown, LaTeX or CSV. The rules, in one place:

* **Runs.** A run counts for an expected (cell, seed) when its ``cell`` is one of ``cells``, its
  seed is one of ``seeds`` and it is not marked ``stale``; every other run is *stale* and only
  counted. Of several runs for one (cell, seed) the COMPLETE one with the highest trial number
  wins; without a COMPLETE one, the latest run's state says why the value is missing.
* **Values.** An entry is one metric of one cell under one condition, over the complete seeds:
  the mean and the sample std (ddof=1) and the count.
* **Best and second best** per column (group x metric), among the rows of one block and one
  condition, by the metric's direction. Ranks use the printed value (rounded to the metric's
  decimals), so equal printed values tie and share a mark; the second best is the next
  distinct printed value. A column with fewer than two values marks nothing; second best
  needs three.
* **Significance.** An entry is tested against its reference: the same row's entry in the
  group it ``compare_to`` (Ours vs Baseline), else the ``baseline`` row's entry in the same
  block, group and condition. Welch's t-test (``stats.welch_p``) runs when both sides have at
  least 3 seeds; p < ``spec.significance`` marks the entry.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from importlib import resources
from typing import TYPE_CHECKING, Any

from cops.errors import ConfigError
from cops.schema import COL_CELL, COL_SEED, COL_STALE, COL_STATE, COL_TRIAL, CellRef
from cops.tables.render import (
    latex_escape,
    metric_column_names,
    to_csv,
    to_frame,
    to_latex,
    to_markdown,
)
from cops.tables.spec import (
    NO_GROUP,
    ConditionValue,
    Group,
    KeyColumn,
    MetricColumn,
    TableSpec,
    Text,
    default_unit,
    values_equal,
)
from cops.tables.stats import mean_std, welch_p

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "Block",
    "Entry",
    "Row",
    "RunCounts",
    "Table",
    "build_table",
    "metric_key",
]

UNSET = Text(text="-", latex="-", csv="")
CHECK = Text(text="✓", latex=r"\checkmark", csv="yes")
NO_CHECK = Text(text="", latex="", csv="no")


def metric_key(condition: str, metric: str) -> str:
    """The tracked metric key of a test value: ``test/<condition>/<metric>``.

    ``condition`` may be ``<condition>/dense``: the same metric against the dense GT that only
    synthetic data has (``test/rain/dense/rmse``).
    """
    return f"test/{condition}/{metric}"


@dataclass(frozen=True)
class Entry:
    """One printed value: a metric of one cell under one condition, over its seeds.

    Attributes:
        values: the metric of each complete seed, in seed order (metres or 1/km, 1/m).
        expected: how many seeds the sweep asks for.
        mean, std: over ``values``; std (ddof=1) is None below two values.
        rank: 1 for the best of its column, 2 for the second best, else None.
        p_value: Welch's t-test against ``reference`` (None when not tested).
        significant: p_value < the spec's level.
        delta: mean minus the mean of the compared group (``compare_to``), else None.
        paper: the paper's value for this entry (``compare_paper``), else None.
        seeds: the seed of each value.
    """

    values: tuple[float, ...]
    expected: int
    mean: float | None
    std: float | None
    rank: int | None = None
    p_value: float | None = None
    significant: bool = False
    delta: float | None = None
    paper: float | None = None
    seeds: tuple[int, ...] = ()  # the seed of each of ``values``

    @property
    def n(self) -> int:
        return len(self.values)

    def by_seed(self) -> dict[int, float]:
        """Each complete seed's value."""
        return dict(zip(self.seeds, self.values, strict=True))


@dataclass
class Row:
    """One table row: the cells that agree on every key column, under one condition.

    Attributes:
        keys: the key columns' display text, left to right (the condition column last).
        condition: the test condition of every entry in the row.
        cells: group id -> the cell shown in that group ("" without groups).
        entries: (group id, metric) -> entry; absent where the row has no cell in the group.
    """

    keys: tuple[Text, ...]
    condition: ConditionValue
    cells: dict[str, CellRef]
    entries: dict[tuple[str, str], Entry] = field(default_factory=dict)
    raw: tuple[str, ...] = ()  # the key columns' identity (values before display)

    @property
    def shade(self) -> bool:
        return self.condition.shade


@dataclass
class Block:
    """A section of the table with its own header (one per ``blocks`` value, or the table)."""

    label: Text | None
    units: dict[str, str | None]
    rows: list[Row]


@dataclass(frozen=True)
class RunCounts:
    """Why entries are missing, over every expected (cell, seed) of the table.

    ``missing``: never started (no run); ``queued``: WAITING; ``running``: RUNNING;
    ``failed``: FAIL; ``pruned``: PRUNED; ``stale``: runs left out because their cell or seed
    is not in the current spec; ``lacking``: complete runs without one of the table's metrics.
    """

    expected: int = 0
    complete: int = 0
    missing: int = 0
    queued: int = 0
    running: int = 0
    failed: int = 0
    pruned: int = 0
    stale: int = 0
    lacking: int = 0

    @property
    def incomplete(self) -> int:
        return self.expected - self.complete


@dataclass
class Table:
    """A laid-out table; render with ``to_markdown``, ``to_latex``, ``to_csv``, ``to_frame``."""

    spec: TableSpec
    blocks: list[Block]
    seeds: tuple[int, ...]
    counts: RunCounts
    baseline: Text | None = None  # the baseline row, as printed (for the footnote)
    tests: int = 0  # significance tests run
    compare_paper: bool = False

    @property
    def key_columns(self) -> tuple[KeyColumn, ...]:
        return self.spec.columns or (KeyColumn(id="cell", title=Text(text="Cell")),)

    @property
    def groups(self) -> tuple[Group | None, ...]:
        return self.spec.groups or (None,)

    @property
    def metrics(self) -> tuple[MetricColumn, ...]:
        return self.spec.metrics

    @property
    def rows(self) -> list[Row]:
        return [row for block in self.blocks for row in block.rows]

    def to_markdown(self) -> str:
        return to_markdown(self)

    def to_latex(self, *, standalone: bool = False) -> str:
        return to_latex(self, standalone=standalone)

    def to_csv(self, *, per_seed: bool = False) -> str:
        return to_csv(self, per_seed=per_seed)

    def to_frame(self) -> pd.DataFrame:
        return to_frame(self)

    def render(self, fmt: str, *, per_seed: bool = False) -> str:
        """``fmt`` is ``markdown``, ``latex`` or ``csv``; ``per_seed`` adds each seed's value
        to the CSV (``<col>_seed<s>``)."""
        if fmt == "markdown":
            return self.to_markdown()
        if fmt == "latex":
            return self.to_latex()
        if fmt == "csv":
            return self.to_csv(per_seed=per_seed)
        raise ConfigError(
            f"unknown format {fmt!r}; expected markdown, latex or csv", field="format"
        )


# ---------------------------------------------------------------------------------------------
# key columns
# ---------------------------------------------------------------------------------------------


def _matches(config: Mapping[str, Any], where: Mapping[str, Any]) -> bool:
    return all(values_equal(config.get(k), v) for k, v in where.items())


def _identity(value: Any) -> str:
    # JSON keeps True and 1 apart and makes lists hashable.
    return json.dumps(value, sort_keys=True, default=str)


def _show(column: KeyColumn, cell: CellRef) -> tuple[str, Text]:
    """(identity, display) of ``column`` for ``cell``."""
    if column.key is None:
        return _identity(cell.label), Text(text=cell.label)
    if column.when and not _matches(cell.config, column.when):
        return "unset", UNSET
    value = cell.config.get(column.key)
    for entry in column.values:
        if values_equal(entry.value, value):
            return _identity(value), entry.text
    if column.check:
        return _identity(bool(value)), CHECK if value else NO_CHECK
    if value is None:
        return "unset", UNSET
    if isinstance(value, float) and column.decimals is not None:
        return _identity(value), Text(text=f"{value:.{column.decimals}f}")
    if isinstance(value, bool):
        return _identity(value), Text(text=str(value).lower())
    return _identity(value), Text(text=str(value))


def _group_of(spec: TableSpec, cell: CellRef) -> str:
    if not spec.groups:
        return NO_GROUP
    found = [g.id for g in spec.groups if _matches(cell.config, g.where)]
    if len(found) != 1:
        what = "no column group" if not found else f"several column groups {found}"
        raise ConfigError(
            f"cell {cell.label!r} matches {what}; each cell must match exactly one group's where",
            field="table.groups",
        )
    return found[0]


# ---------------------------------------------------------------------------------------------
# runs
# ---------------------------------------------------------------------------------------------


def _seed(value: Any) -> int | None:
    try:
        if value is None or (isinstance(value, float) and math.isnan(value)):
            return None
        return int(value)
    except (TypeError, ValueError):
        return None


@dataclass
class _Runs:
    complete: dict[tuple[str, int], Mapping[str, Any]]  # (cell, seed) -> the chosen run row
    states: dict[tuple[str, int], str]  # (cell, seed) -> state of the latest run (incomplete)
    stale: int


def _collect_runs(
    runs: pd.DataFrame | None, cell_ids: set[str], seeds: set[int], keys: Sequence[str]
) -> _Runs:
    out = _Runs(complete={}, states={}, stale=0)
    if runs is None or len(runs) == 0:
        return out
    for name in (COL_CELL, COL_SEED, COL_STATE):
        if name not in runs.columns:
            raise ConfigError(f"the results frame has no {name!r} column", field="runs")
    wanted = [c for c in (COL_CELL, COL_SEED, COL_STATE, COL_TRIAL, COL_STALE) if c in runs]
    wanted += [k for k in keys if k in runs.columns]
    best_trial: dict[tuple[str, int], float] = {}
    latest_trial: dict[tuple[str, int], float] = {}
    # to_dict("records") over the needed columns only: one pass, no per-row pandas indexing.
    for order, rec in enumerate(runs[wanted].to_dict("records")):
        seed = _seed(rec.get(COL_SEED))
        cell = rec.get(COL_CELL)
        stale = rec.get(COL_STALE)
        if cell not in cell_ids or seed not in seeds or (stale is True or stale == 1):
            out.stale += 1
            continue
        assert seed is not None and isinstance(cell, str)
        trial = rec.get(COL_TRIAL)
        trial_order = float(trial) if _seed(trial) is not None else float(order)
        key = (cell, seed)
        if rec[COL_STATE] == "COMPLETE":
            if trial_order >= best_trial.get(key, -math.inf):
                best_trial[key] = trial_order
                out.complete[key] = rec
        elif trial_order >= latest_trial.get(key, -math.inf):
            latest_trial[key] = trial_order
            out.states[key] = str(rec[COL_STATE])
    return out


def _value(run: Mapping[str, Any] | None, key: str) -> float | None:
    if run is None:
        return None
    value = run.get(key)
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None
    return None if math.isnan(number) else number


# ---------------------------------------------------------------------------------------------
# ranking, references, the paper
# ---------------------------------------------------------------------------------------------


def _printed(value: float, decimals: int) -> float:
    return float(f"{value:.{decimals}f}")


def _rank(table: Table) -> None:
    spec = table.spec
    if spec.highlight == "none":
        return
    conditions = spec.highlight_conditions
    for block in table.blocks:
        columns: dict[tuple[str, str, str], list[tuple[Row, tuple[str, str]]]] = {}
        for row in block.rows:
            if conditions is not None and row.condition.value not in conditions:
                continue
            for key, entry in row.entries.items():
                if entry.mean is not None:
                    columns.setdefault((row.condition.value, *key), []).append((row, key))
        for (_, _, metric_name), members in columns.items():
            if len(members) < 2:
                continue
            metric = next(m for m in spec.metrics if m.metric == metric_name)
            sign = 1.0 if metric.goal == "minimize" else -1.0
            printed = {
                id(r): _printed(r.entries[k].mean or 0.0, metric.decimals) for r, k in members
            }
            distinct = sorted({sign * v for v in printed.values()})
            best = distinct[0]
            second = distinct[1] if len(distinct) > 1 and len(members) >= 3 else None
            for row, key in members:
                score = sign * printed[id(row)]
                rank = 1 if score == best else 2 if score == second else None
                if rank is not None:
                    row.entries[key] = replace(row.entries[key], rank=rank)


def _reference_tests(table: Table, cells: Sequence[CellRef]) -> None:
    spec = table.spec
    level = spec.significance
    compare = {g.id: g.compare_to for g in spec.groups if g.compare_to is not None}
    baseline_rows: dict[tuple[int, str, str], Row] = {}  # (block, group, condition) -> row
    if spec.baseline is not None:
        if not any(_matches(c.config, spec.baseline) for c in cells):
            raise ConfigError(
                f"{spec.baseline} matches no cell of the sweep", field="table.baseline"
            )
        for b, block in enumerate(table.blocks):
            for row in block.rows:
                for group, cell in row.cells.items():
                    if not _matches(cell.config, spec.baseline):
                        continue
                    slot = (b, group, row.condition.value)
                    if slot in baseline_rows:
                        raise ConfigError(
                            f"{spec.baseline} matches several rows of one group "
                            f"({baseline_rows[slot].cells[group].label!r} and {cell.label!r})",
                            field="table.baseline",
                        )
                    baseline_rows[slot] = row
                    if table.baseline is None:
                        keys = row.keys[:-1] if spec.conditions is not None else row.keys
                        parts = [k for k in keys if k.text not in ("", "-")]
                        table.baseline = Text(
                            text=" ".join(k.text for k in parts),
                            latex=" ".join(k.latex or latex_escape(k.text) for k in parts),
                        )
    for b, block in enumerate(table.blocks):
        for row in block.rows:
            for (group, metric), entry in list(row.entries.items()):
                if group in compare:
                    ref = row.entries.get((compare[group], metric))
                else:
                    base = baseline_rows.get((b, group, row.condition.value))
                    ref = None if base is None or base is row else base.entries.get((group, metric))
                if ref is None:
                    continue
                delta = None
                if group in compare and entry.mean is not None and ref.mean is not None:
                    delta = entry.mean - ref.mean
                p = welch_p(entry.values, ref.values)
                if p is not None:
                    table.tests += 1
                row.entries[(group, metric)] = replace(
                    entry, delta=delta, p_value=p, significant=p is not None and p < level
                )


def _key_csv_names(table: Table) -> list[str]:
    spec = table.spec
    names = [spec.blocks.id] if spec.blocks else []
    names += [c.id for c in table.key_columns]
    names += [spec.conditions.id] if spec.conditions else []
    return names


def _attach_paper(table: Table) -> None:
    name = table.spec.paper
    if name is None:
        raise ConfigError(
            "this table's spec names no paper table (table.paper)", field="compare_paper"
        )
    text = (resources.files("cops") / "paper_tables" / name).read_text(encoding="utf-8")
    paper = list(csv.DictReader(io.StringIO(text)))
    key_names = _key_csv_names(table)
    long = table.spec.csv_layout == "long"
    if long:
        key_names.append(table.spec.group_column)
    header = list(paper[0]) if paper else []
    absent = [k for k in key_names if k not in header]
    if absent:
        raise ConfigError(
            f"{name} has no column {absent[0]!r} (its columns: {header}); the "
            "key column ids must match the paper's CSV",
            field="table.paper",
        )
    index = {tuple(r[k] for k in key_names): r for r in paper}
    value_names = metric_column_names(table)
    for block in table.blocks:
        for row in block.rows:
            keys = ([block.label.csv_text] if block.label is not None else []) + [
                k.csv_text for k in row.keys
            ]
            for (group, metric), entry in list(row.entries.items()):
                found = index.get(tuple(keys) + ((group,) if long else ()))
                raw = None if found is None else found.get(value_names[(group, metric)])
                if raw is None or raw == "":
                    continue
                row.entries[(group, metric)] = replace(entry, paper=float(raw))


# ---------------------------------------------------------------------------------------------
# build_table
# ---------------------------------------------------------------------------------------------


def build_table(
    spec: TableSpec,
    cells: Sequence[CellRef],
    runs: pd.DataFrame | None,
    *,
    seeds: Sequence[int],
    compare_paper: bool = False,
) -> Table:
    """Lay out ``runs`` (a results frame) over ``cells`` (the current spec's table rows).

    Args:
        spec: the table layout.
        cells: every cell of the current sweep spec, in table order.
        runs: one row per run with columns ``cell``, ``seed``, ``state`` (and ``trial``,
            ``stale``) and the metric keys ``test/<condition>/<metric>``; None = no runs.
        seeds: the seeds the sweep runs for every cell.
        compare_paper: attach the paper's values (``spec.paper``) to each entry.

    Raises:
        ConfigError: the spec does not fit the cells (a cell in no group, two cells on one
            row and group, a baseline matching nothing), naming the field.
    """
    spec = spec.with_groups_from([c.config for c in cells])  # groups_from: one per value
    seeds = tuple(int(s) for s in seeds)
    if not seeds:
        raise ConfigError("a table needs at least one seed", field="seeds")
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"{list(seeds)} lists a seed twice", field="seeds")
    ids = [c.cell_id for c in cells]
    if len(set(ids)) != len(ids):
        dup = next(i for i in ids if ids.count(i) > 1)
        raise ConfigError(f"cell id {dup!r} appears twice", field="cells")
    columns = spec.columns or (KeyColumn(id="cell", title=Text(text="Cell")),)
    conditions = spec.condition_values
    keys = [metric_key(c.value, m.metric) for c in conditions for m in spec.metrics]

    # Cells -> blocks -> rows (in the order the cells come), one cell per (row, group).
    layout: dict[str, tuple[Text | None, dict[tuple[str, ...], dict[str, CellRef]]]] = {}
    row_texts: dict[tuple[str, tuple[str, ...]], tuple[Text, ...]] = {}
    for cell in cells:
        block_id, block_text = _show(spec.blocks, cell) if spec.blocks else ("", None)
        shown = [_show(c, cell) for c in columns]
        raw = tuple(s[0] for s in shown)
        group = _group_of(spec, cell)
        _, rows = layout.setdefault(block_id, (block_text, {}))
        slot = rows.setdefault(raw, {})
        if group in slot:
            where = f" in group {group!r}" if group else ""
            raise ConfigError(
                f"cells {slot[group].label!r} and {cell.label!r} show the same "
                f"key columns{where}; add a key column that tells them apart",
                field="table.columns",
            )
        slot[group] = cell
        row_texts[(block_id, raw)] = tuple(s[1] for s in shown)

    collected = _collect_runs(runs, set(ids), set(seeds), keys)
    counts = {"missing": 0, "queued": 0, "running": 0, "failed": 0, "pruned": 0, "lacking": 0}
    state_names = {"WAITING": "queued", "RUNNING": "running", "FAIL": "failed", "PRUNED": "pruned"}
    for cell_id in ids:
        for seed in seeds:
            run = collected.complete.get((cell_id, seed))
            if run is not None:
                if any(_value(run, k) is None for k in keys):
                    counts["lacking"] += 1
                continue
            state = collected.states.get((cell_id, seed))
            counts[state_names.get(state, "missing") if state else "missing"] += 1

    blocks: list[Block] = []
    for block_id, (block_text, rows) in layout.items():
        block_cells = [c for slot in rows.values() for c in slot.values()]
        units: dict[str, str | None] = {}
        for metric in spec.metrics:
            if metric.unit is not None:
                units[metric.metric] = metric.unit
                continue
            found = {default_unit(metric.metric, c.config.get("data.dataset")) for c in block_cells}
            if len(found) > 1:
                raise ConfigError(
                    f"{metric.metric} has different units in one block "
                    f"({sorted(u or '?' for u in found)}); split the datasets with blocks: "
                    "data.dataset, or set the metric's unit",
                    field="table.metrics",
                )
            units[metric.metric] = found.pop() if found else None
        out_rows: list[Row] = []
        for raw, slot in rows.items():
            texts = row_texts[(block_id, raw)]
            for condition in conditions:
                row_keys = (*texts, condition.text) if spec.conditions is not None else texts
                row = Row(keys=row_keys, condition=condition, cells=dict(slot), raw=raw)
                for group, cell in slot.items():
                    for metric in spec.metrics:
                        key = metric_key(condition.value, metric.metric)
                        values, done = [], []
                        for seed in seeds:
                            v = _value(collected.complete.get((cell.cell_id, seed)), key)
                            if v is not None:
                                values.append(v)
                                done.append(seed)
                        mean, std = mean_std(values)
                        row.entries[(group, metric.metric)] = Entry(
                            values=tuple(values),
                            expected=len(seeds),
                            mean=mean,
                            std=std,
                            seeds=tuple(done),
                        )
                out_rows.append(row)
        blocks.append(Block(label=block_text, units=units, rows=out_rows))

    complete = sum(1 for c in ids for s in seeds if (c, s) in collected.complete)
    table = Table(
        spec=spec,
        blocks=blocks,
        seeds=seeds,
        counts=RunCounts(
            expected=len(ids) * len(seeds),
            complete=complete,
            stale=collected.stale,
            **counts,
        ),
        compare_paper=compare_paper,
    )
    _rank(table)
    _reference_tests(table, cells)
    if compare_paper:
        _attach_paper(table)
    return table
