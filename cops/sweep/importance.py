"""How much each axis of a grid moves the objective: a one-way ANOVA per axis.

optuna-dashboard's *Hyperparameter Importance* (PED-ANOVA) scores a param by where the best
tenth of the trials lie on it, among the trials that have it. On a conditional grid that
answer misleads: with 8 trials the "best tenth" is the single best trial, and when that
trial leaves an axis unset (``L_base`` has no ``n``) the axis scores 0 however much its values
move the objective. cops computes its own figure instead (``grid_importance``), the one the
study's note and the parent MLflow run show (docs/ui.md):

* every COMPLETE trial of a current cell is one observation of the objective: the seeds of
  a cell are its replicates;
* for each varied axis of the grid (``grid_axes``: every config key whose resolved value
  differs between cells) the observations are split by the axis's value, an unset value
  (null, shown ``-``) being a group of its own, and ``one_way_anova`` gives eta squared
  (the share of the objective's variance between those groups), F and p, and each value's
  part of the share;
* an axis whose share cannot be computed (one value among the trials done, or every value
  equal) says why, and shows no number.

Each axis is split on its own, so the shares of two axes overlap where the grid nests them
(the cells that set ``psi_max`` all have ``n=60``) and need not sum to 1.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from cops import schema
from cops.sweep.cells import display_value
from cops.tables.stats import one_way_anova

if TYPE_CHECKING:
    from cops.sweep.study import Sweep

__all__ = ["AxisImportance", "GridImportance", "ValueShare", "grid_importance"]

#: The parent run's metrics: ``importance/<axis>`` is the axis's eta squared.
METRIC_PREFIX = "importance/"


@dataclass(frozen=True)
class ValueShare:
    """One value of an axis: its trials, their mean objective and its part of the share."""

    value: str  # as a label shows it (``-`` for unset)
    trials: int
    mean: float
    share: float | None  # n_g (mean_g - mean)^2 / SS_total


@dataclass(frozen=True)
class AxisImportance:
    """One axis: eta squared, F and p of the split by its values, or why there are none."""

    axis: str
    values: tuple[ValueShare, ...]
    eta_squared: float | None
    f: float | None
    p: float | None
    why_none: str | None = None  # set exactly when eta_squared is None


@dataclass(frozen=True)
class GridImportance:
    """``grid_importance``: the objective, what was counted, and one entry per varied axis."""

    metric: str
    trials: int  # observations: COMPLETE (cell, seed) pairs of the current cells
    cells: int  # cells with at least one
    expected: int  # cells x seeds of the spec
    axes: tuple[AxisImportance, ...]

    def metrics(self) -> dict[str, float]:
        """``importance/<axis>`` -> eta squared, for the axes that have one."""
        return {
            f"{METRIC_PREFIX}{a.axis}": a.eta_squared
            for a in self.axes
            if a.eta_squared is not None
        }

    def to_dict(self) -> dict[str, Any]:
        """Plain data (``importance.json`` on the parent run)."""
        return {
            "method": "one-way ANOVA per axis, seeds as replicates (eta squared)",
            "metric": self.metric,
            "trials": self.trials,
            "cells": self.cells,
            "expected": self.expected,
            "axes": [
                {
                    "axis": a.axis,
                    "eta_squared": a.eta_squared,
                    "f": None if a.f is None or math.isinf(a.f) else a.f,
                    "p": a.p,
                    "why_none": a.why_none,
                    "values": [
                        {"value": v.value, "trials": v.trials, "mean": v.mean, "share": v.share}
                        for v in a.values
                    ],
                }
                for a in self.axes
            ],
        }

    def to_markdown(self) -> str:
        """Two tables: eta squared, F and p per axis, then each value's trials, mean and part."""
        missing = max(self.expected - self.trials, 0)
        lines = [
            f"`{self.metric}` of {self.trials} COMPLETE trials of {self.cells} cells, the seeds "
            "of a cell its replicates"
            + (
                f" ({missing} of the {self.expected} cells x seeds the spec expects are not "
                "complete and not counted)"
                if missing
                else ""
            )
            + ", split by one axis at a time. eta² is the share of the variance between the "
            "axis's values (`-`: unset, a value of its own); each axis is split on its own, "
            "so the shares of nested axes overlap.",
            "",
            "| axis | eta² | F | p | values |",
            "| --- | --- | --- | --- | --- |",
        ]
        for a in self.axes:
            if a.eta_squared is None:
                lines.append(f"| `{a.axis}` | none: {a.why_none} | | | {len(a.values)} |")
                continue
            lines.append(
                f"| `{a.axis}` | {_fmt(a.eta_squared)} | {_fmt(a.f)} | {_fmt(a.p)} "
                f"| {len(a.values)} |"
            )
        lines += [
            "",
            "| axis | value | trials | mean | part of eta² |",
            "| --- | --- | --- | --- | --- |",
        ]
        for a in self.axes:
            for v in a.values:
                share = "" if v.share is None else _fmt(v.share)
                lines.append(f"| `{a.axis}` | {v.value} | {v.trials} | {v.mean:.4g} | {share} |")
        return "\n".join(lines) + "\n"


def _fmt(x: float | None) -> str:
    """Two decimals, or two significant digits below 0.01, so that no small value reads 0."""
    if x is None:
        return ""
    if math.isinf(x):
        return "inf"
    if x == 0 or abs(x) >= 0.01:
        return f"{x:.2f}"
    return f"{x:.2g}"


def _value(value: Any) -> str:
    if isinstance(value, (list, dict)):
        return json.dumps(value, sort_keys=True)
    return display_value(value)


def axis_importance(
    axis: str, observations: Sequence[tuple[Mapping[str, Any], float]]
) -> AxisImportance:
    """The split of ``observations`` (a cell's flat config, one objective value) by ``axis``."""
    groups: dict[str, list[float]] = {}
    for flat, y in observations:
        groups.setdefault(_value(flat.get(axis)), []).append(y)
    anova = one_way_anova(list(groups.values()))
    shares = anova.shares or (None,) * len(groups)
    values = tuple(
        ValueShare(v, len(ys), math.fsum(ys) / len(ys), s)
        for (v, ys), s in zip(groups.items(), shares, strict=True)
    )
    why = None
    if anova.eta_squared is None:
        why = (
            f"one value so far ({next(iter(groups), '?')})"
            if len(groups) < 2
            else "the objective is the same in every trial"
        )
    return AxisImportance(axis, values, anova.eta_squared, anova.f, anova.p, why)


def grid_importance(sweep: Sweep) -> GridImportance | None:
    """The objective's one-way ANOVA per varied axis of a grid sweep (see the module's
    docstring); None for a search, a grid without a varied axis, or before any trial is
    COMPLETE."""
    if sweep.is_search:
        return None
    axes = list(sweep.grid_axes)
    metric = sweep.spec.objective.metric
    cells = sweep.results(by="cell")
    if not axes or cells.empty or f"{metric}:seeds" not in cells.columns:
        return None
    flat = {c.cell_id: c.flat for c in sweep.resolved_cells()}
    observations: list[tuple[Mapping[str, Any], float]] = []
    counted = 0
    for record in cells.to_dict("records"):
        config = flat.get(str(record[schema.COL_CELL]))
        per_seed = record[f"{metric}:seeds"]
        if config is None or not isinstance(per_seed, Mapping):
            continue
        ys = [float(v) for v in per_seed.values() if v == v]  # NaN never counts
        observations += [(config, y) for y in ys]
        counted += bool(ys)
    if not observations:
        return None
    return GridImportance(
        metric=metric,
        trials=len(observations),
        cells=counted,
        expected=sweep.expected(),
        axes=tuple(axis_importance(a, observations) for a in axes),
    )
