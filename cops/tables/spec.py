"""``TableSpec``: the ``table:`` block of a sweep spec, declaring a table's layout as data.

A table is laid out from the sweep's cells (``cops.sweep.schema.CellRef``) and their runs:

* **key columns** (``columns``) on the left show a config value of each row's cell
  (``loss.contrastive.n``), through a value map (``{nlspn: NLSPN}``), a check mark, or ``-``
  where the value is unset or a ``when`` guard does not hold;
* **blocks** (optional) split the rows into sections with their own header and units
  (``data.dataset``: MS2 | ViViD);
* **conditions** (optional) expand each row into one row per test condition
  (Day | Night | Rain | Average): the metric key is ``test/<condition>/<metric>``;
* **groups** (optional) put cells side by side as column groups, each selected by a ``where``
  on config keys (``data.modality: thermal``); a group may ``compare_to`` another and then
  shows its signed difference from it (Baseline | Ours);
* **metrics**: RMSE, MAE, iRMSE, iMAE with their units and directions.

A row is the set of cells that agree on every key column (and block): one per group. Nothing in
a spec names Python code; every option is a value.

Example (the n / psi_max ablation)::

    table:
      paper: ablation_contr.csv
      key_title: Method
      metric_title: Metrics
      columns:
        - id: loss
          title: Loss objectives
          key: loss.contrastive.enabled
          values: {false: L_base, true: L_base + L_contr}
          merge: true
        - {id: n, title: n, key: loss.contrastive.n, when: {loss.contrastive.enabled: true}}
      metrics: [rmse, mae]
      baseline: {loss.contrastive.enabled: false}
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from functools import cache
from importlib import resources
from typing import Annotated, Any, Literal

from pydantic import (
    BeforeValidator,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from cops import schema
from cops._util import Frozen, validation_error
from cops.config import TrainConfig, flatten
from cops.errors import ConfigError

__all__ = [
    "NO_GROUP",
    "ConditionValue",
    "Conditions",
    "Group",
    "KeyColumn",
    "KeyValue",
    "MetricColumn",
    "PlotSpec",
    "Reference",
    "TableSpec",
    "Text",
    "default_unit",
    "load_table_spec",
    "paper_files",
    "values_equal",
]

Scalar = str | int | float | bool | None

NO_GROUP = ""  # the group id of a table without column groups

_METRIC_NAME = re.compile(r"^[a-z][a-z0-9_]*$")
_ID = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
# A test condition, optionally against the dense GT of synthetic data (``all/dense``): the
# ``<condition>`` part of ``test/<condition>/<metric>`` as ``cops.train.fit`` logs it.
_CONDITION = re.compile(r"^[a-z][a-z0-9_]*(/dense)?$")


def default_unit(metric: str, dataset: str | None) -> str | None:
    """The unit the paper prints for ``metric`` on ``dataset`` (``"1/km"`` for MS2 iRMSE)."""
    by_dataset = schema.METRIC_UNITS.get(metric, {})
    if dataset is None:
        units = set(by_dataset.values())
        return units.pop() if len(units) == 1 else None
    return by_dataset.get(dataset)


@cache
def paper_files() -> tuple[str, ...]:
    """The paper's tables shipped in the package (``cops/paper_tables/*.csv``)."""
    folder = resources.files("cops") / "paper_tables"
    if not folder.is_dir():
        return ()
    return tuple(sorted(p.name for p in folder.iterdir() if p.name.endswith(".csv")))


def values_equal(a: Any, b: Any) -> bool:
    """Config-value equality where ``True`` is not ``1`` and ``60`` equals ``60.0``."""
    if isinstance(a, bool) or isinstance(b, bool):
        return type(a) is type(b) and a == b
    if a is None or b is None:
        return a is None and b is None
    return bool(a == b)


@cache
def _config_keys() -> tuple[frozenset[str], frozenset[str]]:
    """(leaf keys, open prefixes) of TrainConfig: keys under an open prefix are free-form."""
    flat = flatten(TrainConfig())
    leaves = frozenset(flat)
    # A leaf that defaults to a dict or None may hold sub-keys (network.options.*).
    open_prefixes = frozenset(k for k, v in flat.items() if v is None or isinstance(v, dict))
    return leaves, open_prefixes


def _check_config_key(key: str) -> str:
    leaves, open_prefixes = _config_keys()
    if key in leaves or any(key.startswith(p + ".") for p in open_prefixes):
        return key
    close = sorted(k for k in leaves if k.split(".")[-1] == key.split(".")[-1])
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise ValueError(f"unknown config key {key!r}{hint}")


def _check_where(where: Mapping[str, Any]) -> dict[str, Any]:
    for key in where:
        _check_config_key(key)
    return dict(where)


class Text(Frozen):
    """A piece of display text in each output format; a plain string sets all three."""

    text: str = Field(description="Markdown / terminal text")
    latex: str | None = Field(None, description="raw LaTeX; None = `text`, escaped")
    csv: str | None = Field(None, description="CSV text; None = `text`")

    @property
    def csv_text(self) -> str:
        return self.text if self.csv is None else self.csv


def _to_text(value: Any) -> Any:
    if isinstance(value, str | int | float) and not isinstance(value, bool):
        return {"text": str(value)}
    return value


TextLike = Annotated[Text, BeforeValidator(_to_text)]


class KeyValue(Frozen):
    """One entry of a key column's value map: a config value and how it prints."""

    value: Scalar
    text: TextLike


def _to_value_list(value: Any) -> Any:
    # YAML mappings give bool / null / int keys ({false: L_base}); keep them as a list of pairs
    # so that True and 1 never collide as dict keys.
    if isinstance(value, Mapping):
        return [{"value": k, "text": v} for k, v in value.items()]
    return value


class KeyColumn(Frozen):
    """A column that shows one config value of the row's cell (or its label)."""

    id: str = Field(description="column name in CSV and the paper's CSV")
    title: TextLike
    key: str | None = Field(None, description="dotted config key; None = the cell's label")
    values: Annotated[tuple[KeyValue, ...], BeforeValidator(_to_value_list)] = ()
    when: dict[str, Scalar] = Field(
        default_factory=dict, description="show the value only where these keys hold, else '-'"
    )
    check: bool = Field(False, description="a check mark for true, blank for false")
    decimals: int | None = Field(None, ge=0, le=12, description="fixed decimals for floats")
    merge: bool = Field(False, description="merge equal consecutive values (LaTeX multirow)")

    @field_validator("id")
    @classmethod
    def _id(cls, value: str) -> str:
        if not _ID.match(value):
            raise ValueError(f"{value!r} is not a column name (letters, digits, _)")
        return value

    @field_validator("key")
    @classmethod
    def _key(cls, value: str | None) -> str | None:
        return None if value is None else _check_config_key(value)

    @field_validator("when")
    @classmethod
    def _when(cls, value: dict[str, Scalar]) -> dict[str, Scalar]:
        return _check_where(value)

    @model_validator(mode="after")
    def _unique_values(self) -> KeyColumn:
        for i, a in enumerate(self.values):
            if any(values_equal(a.value, b.value) for b in self.values[:i]):
                raise ValueError(f"value {a.value!r} is mapped twice")
        if self.key is None and (self.values or self.when or self.check):
            raise ValueError("values, when and check need a config key")
        return self


class ConditionValue(Frozen):
    """A test condition: ``value`` is the ``<condition>`` of ``test/<condition>/<metric>``."""

    value: str
    text: TextLike
    shade: bool = Field(False, description="shade the row in LaTeX (the paper's Average)")

    @field_validator("value")
    @classmethod
    def _value(cls, value: str) -> str:
        if not _CONDITION.match(value):
            raise ValueError(f"{value!r} is not a condition name (lowercase, e.g. night)")
        return value


class Conditions(Frozen):
    """Expand each row into one row per test condition, shown in a key column."""

    id: str = "testset"
    title: TextLike = Text(text="TestSet")
    values: tuple[ConditionValue, ...] = Field(min_length=1)

    @model_validator(mode="after")
    def _unique(self) -> Conditions:
        names = [c.value for c in self.values]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"condition {sorted(dup)[0]!r} is listed twice")
        return self


class Group(Frozen):
    """A column group: the cells matching ``where``, side by side with the other groups."""

    id: str = Field(description="CSV prefix (wide) or value of `group_column` (long)")
    text: TextLike
    where: dict[str, Scalar] = Field(min_length=1)
    compare_to: str | None = Field(None, description="show the signed difference from this group")

    @field_validator("id")
    @classmethod
    def _id(cls, value: str) -> str:
        if not _ID.match(value):
            raise ValueError(f"{value!r} is not a group id (letters, digits, _)")
        return value

    @field_validator("where")
    @classmethod
    def _where(cls, value: dict[str, Scalar]) -> dict[str, Scalar]:
        return _check_where(value)


def _to_metric(value: Any) -> Any:
    return {"metric": value} if isinstance(value, str) else value


class MetricColumn(Frozen):
    """A metric column: ``metric`` is the last part of ``test/<condition>/<metric>``."""

    metric: str
    title: TextLike | None = Field(None, description="None = RMSE, MAE, iRMSE, iMAE")
    unit: str | None = Field(None, description="None = the dataset's unit (docs/method.md §9.3)")
    decimals: int = Field(3, ge=0, le=12)
    direction: Literal["minimize", "maximize"] | None = Field(
        None, description="None = the metric's known direction"
    )

    @field_validator("metric")
    @classmethod
    def _metric(cls, value: str) -> str:
        if not _METRIC_NAME.match(value):
            raise ValueError(f"{value!r} is not a metric name (lowercase, e.g. rmse)")
        return value

    @model_validator(mode="after")
    def _known_direction(self) -> MetricColumn:
        if self.direction is None and self.metric not in schema.METRIC_DIRECTIONS:
            known = sorted(schema.METRIC_DIRECTIONS)
            raise ValueError(
                f"metric {self.metric!r} has no known direction; set direction: minimize or "
                f"maximize (known metrics: {known})"
            )
        return self

    @property
    def goal(self) -> Literal["minimize", "maximize"]:
        return self.direction or schema.metric_direction(self.metric)

    @property
    def title_text(self) -> Text:
        return self.title or Text(text=schema.METRIC_TITLES.get(self.metric, self.metric))


class Reference(Frozen):
    """A horizontal reference line in a line plot: the cell matching ``where`` (L_base)."""

    where: dict[str, Scalar] = Field(min_length=1)
    label: str

    @field_validator("where")
    @classmethod
    def _where(cls, value: dict[str, Scalar]) -> dict[str, Scalar]:
        return _check_where(value)


class PlotSpec(Frozen):
    """One PNG. ``line``: a metric against the config key ``x`` over the cells matching
    ``where`` (one line per group), seed std as error bars. ``bars``: one panel per condition,
    the rows along x, one bar per group (thermal vs RGB)."""

    kind: Literal["line", "bars"]
    name: str | None = Field(None, description="file stem; None = derived from kind and x")
    x: str | None = Field(None, description="line: the swept dotted config key")
    x_label: str | None = None
    log_x: bool = False
    where: dict[str, Scalar] = Field(default_factory=dict)
    metrics: tuple[str, ...] = Field((), description="() = every metric of the table")
    references: tuple[Reference, ...] = ()

    @field_validator("x")
    @classmethod
    def _x(cls, value: str | None) -> str | None:
        return None if value is None else _check_config_key(value)

    @field_validator("where")
    @classmethod
    def _where(cls, value: dict[str, Scalar]) -> dict[str, Scalar]:
        return _check_where(value)

    @field_validator("name")
    @classmethod
    def _name(cls, value: str | None) -> str | None:
        if value is not None and not re.match(r"^[A-Za-z0-9_.-]+$", value):
            raise ValueError(f"{value!r} is not a file stem (letters, digits, _ . -)")
        return value

    @model_validator(mode="after")
    def _line_needs_x(self) -> PlotSpec:
        if self.kind == "line" and self.x is None:
            raise ValueError("a line plot needs x: the swept config key")
        if self.kind == "bars" and (self.x is not None or self.references):
            raise ValueError("a bars plot takes no x or references")
        return self

    @property
    def stem(self) -> str:
        if self.name:
            return self.name
        if self.kind == "line":
            assert self.x is not None
            return f"{'_'.join(self.metrics) or 'metrics'}_vs_{self.x.split('.')[-1]}"
        return f"{'_'.join(self.metrics) or 'metrics'}_bars"


class TableSpec(Frozen):
    """The layout of one table (module docstring). Every field is optional but ``metrics``."""

    caption: str = ""
    columns: tuple[KeyColumn, ...] = Field(
        (), description="key columns, left to right; () = one column with the cell label"
    )
    blocks: KeyColumn | None = Field(None, description="sections with their own header")
    conditions: Conditions | None = None
    condition: str = Field(
        "all", description="the condition of every value when `conditions` is not given"
    )
    groups: tuple[Group, ...] = ()
    groups_from: str | None = Field(
        None,
        description="one column group per value of this dotted config key, in the cells' "
        "order (the pivot shortcut for `groups`)",
    )
    metrics: tuple[Annotated[MetricColumn, BeforeValidator(_to_metric)], ...] = Field(min_length=1)
    baseline: dict[str, Scalar] | None = Field(
        None, description="the row every other row is tested against (Welch, >= 3 seeds)"
    )
    significance: float = Field(0.05, gt=0, lt=1, description="p-value below which to mark")
    highlight: Literal["best", "none"] = "best"
    highlight_conditions: tuple[str, ...] | None = Field(
        None, description="rank only the rows of these conditions (the paper: [all])"
    )
    key_title: TextLike | None = Field(None, description="super-header over the key columns")
    metric_title: TextLike | None = Field(None, description="super-header over the metrics")
    csv_layout: Literal["wide", "long"] = Field(
        "wide", description="long: one CSV row per group, named in `group_column`"
    )
    group_column: str = "variant"
    paper: str | None = Field(None, description="the paper's table: a file in cops/paper_tables")
    plots: tuple[PlotSpec, ...] = ()

    @field_validator("baseline")
    @classmethod
    def _baseline(cls, value: dict[str, Scalar] | None) -> dict[str, Scalar] | None:
        if value is not None and not value:
            raise ValueError("baseline needs at least one config key")
        return None if value is None else _check_where(value)

    @field_validator("condition")
    @classmethod
    def _condition(cls, value: str) -> str:
        if not _CONDITION.match(value):
            raise ValueError(f"{value!r} is not a condition name (lowercase, e.g. all)")
        return value

    @field_validator("paper")
    @classmethod
    def _paper(cls, value: str | None) -> str | None:
        if value is not None and value not in paper_files():
            raise ValueError(f"unknown paper table {value!r}; expected one of {paper_files()}")
        return value

    @model_validator(mode="after")
    def _consistent(self) -> TableSpec:
        ids = [c.id for c in self.columns]
        ids += [self.blocks.id] if self.blocks else []
        ids += [self.conditions.id] if self.conditions else []
        ids += [self.group_column] if self.csv_layout == "long" else []
        dup = {i for i in ids if ids.count(i) > 1}
        if dup:
            raise ValueError(f"column id {sorted(dup)[0]!r} is used twice")
        metrics = [m.metric for m in self.metrics]
        dup = {m for m in metrics if metrics.count(m) > 1}
        if dup:
            raise ValueError(f"metric {sorted(dup)[0]!r} is listed twice")
        groups = [g.id for g in self.groups]
        dup = {g for g in groups if groups.count(g) > 1}
        if dup:
            raise ValueError(f"group {sorted(dup)[0]!r} is listed twice")
        for group in self.groups:
            if group.compare_to is not None and (
                group.compare_to not in groups or group.compare_to == group.id
            ):
                others = [g for g in groups if g != group.id]
                raise ValueError(
                    f"group {group.id!r}: compare_to {group.compare_to!r} is not another group "
                    f"(expected one of {others})"
                )
        if self.groups_from is not None:
            _check_config_key(self.groups_from)
            if self.groups:
                raise ValueError("give groups or groups_from, not both")
        if self.csv_layout == "long" and not (self.groups or self.groups_from):
            raise ValueError("csv_layout: long needs groups")
        if self.highlight_conditions is not None:
            known = [c.value for c in self.conditions.values] if self.conditions else []
            known = known or [self.condition]
            for name in self.highlight_conditions:
                if name not in known:
                    raise ValueError(
                        f"highlight_conditions: {name!r} is not a condition of the table "
                        f"(expected one of {known})"
                    )
        for plot in self.plots:
            for metric in plot.metrics:
                if metric not in metrics:
                    raise ValueError(
                        f"plot {plot.stem!r}: metric {metric!r} is not in the table "
                        f"(expected one of {metrics})"
                    )
        return self

    def with_groups_from(self, configs: Sequence[Mapping[str, Any]]) -> TableSpec:
        """The spec with ``groups_from`` expanded into one ``Group`` per value of its key
        over ``configs`` (the cells' flattened configs, in table order); unchanged without."""
        key = self.groups_from
        if key is None:
            return self
        values: list[Any] = []
        for config in configs:
            value = config.get(key)
            if not any(type(value) is type(v) and value == v for v in values):
                values.append(value)
        groups = []
        for value in values:
            text = (
                "-"
                if value is None
                else str(value).lower()
                if isinstance(value, bool)
                else str(value)
            )
            leaf = key.rsplit(".", 1)[-1]
            gid = re.sub(r"[^A-Za-z0-9_]+", "_", f"{leaf}_{text}").strip("_")
            groups.append(Group(id=gid, text=Text(text=text), where={key: value}))
        return self.model_copy(update={"groups": tuple(groups), "groups_from": None})

    @property
    def condition_values(self) -> tuple[ConditionValue, ...]:
        """The conditions of the table's rows (one fixed condition when none are declared)."""
        if self.conditions is not None:
            return self.conditions.values
        return (ConditionValue(value=self.condition, text=Text(text=self.condition)),)


def load_table_spec(raw: Any, *, source: str | None = None) -> TableSpec:
    """Validate a ``table:`` block; errors become one-line ``ConfigError`` naming the field.

    ``source`` names where the block came from, before its field
    (``sweeps/ablation_contr.yaml: table.columns[0].key: ...``).
    """
    if isinstance(raw, TableSpec):
        return raw
    if not isinstance(raw, Mapping):
        raise ConfigError(
            f"expected a mapping, got {type(raw).__name__}", source=source, field="table"
        )
    try:
        return TableSpec.model_validate(dict(raw))
    except ValidationError as exc:
        raise validation_error(exc, ConfigError, source=source, prefix="table") from None
