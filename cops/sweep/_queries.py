"""Read-only questions about a sweep's study: counts, progress, results, the best trial, and
the studies in a storage. None of them creates a database, a study or a folder."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from cops import schema
from cops.sweep.storage import has_record, open_storage, storage_exists, study_storage_id
from cops.tables.sources import optuna_rows, results_frame

if TYPE_CHECKING:
    import optuna
    import pandas as pd

    from cops.sweep.study import Sweep

__all__ = [
    "Progress",
    "StudyInfo",
    "best",
    "best_cell",
    "cell_results",
    "list_studies",
    "progress",
    "results",
    "status",
]


@dataclass(frozen=True)
class Progress:
    """Where a sweep stands: cell x seed pairs (grid) or trials (search)."""

    expected: int
    done: int
    running: int
    waiting: int
    failed: int
    pruned: int = 0

    @property
    def finished(self) -> bool:
        return self.done >= self.expected


@dataclass(frozen=True)
class StudyInfo:
    """One study in a storage (``list_studies``)."""

    name: str
    profile: str | None
    spec_hash: str | None
    counts: Mapping[str, int] = field(default_factory=dict)
    #: Whether it carries a sweep record, so that a worker can join it by name alone.
    recorded: bool = False

    @property
    def n_trials(self) -> int:
        return sum(self.counts.values())

    @property
    def unfinished(self) -> bool:
        """Trials WAITING or RUNNING: a worker that joins has something to do or wait on."""
        return bool(self.counts.get("WAITING") or self.counts.get("RUNNING"))


def _trials(sweep: Sweep) -> list[optuna.trial.FrozenTrial]:
    study = sweep.study()
    return [] if study is None else study.get_trials(deepcopy=False)


def _counts(trials: list[optuna.trial.FrozenTrial]) -> dict[str, int]:
    counts = dict.fromkeys(schema.RUN_STATES, 0)
    for t in trials:
        counts[t.state.name] = counts.get(t.state.name, 0) + 1
    return counts


def status(sweep: Sweep) -> dict[str, int]:
    """Trials per state name (``COMPLETE``, ``FAIL``, ``PRUNED``, ``RUNNING``, ``WAITING``)."""
    return _counts(_trials(sweep))


def progress(sweep: Sweep) -> Progress:
    """Done / expected for the current cells, with running, waiting and failed counts."""
    from optuna.trial import TrialState

    trials = _trials(sweep)
    running = sum(1 for t in trials if t.state == TrialState.RUNNING)
    waiting = sum(1 for t in trials if t.state == TrialState.WAITING)
    pruned = sum(1 for t in trials if t.state == TrialState.PRUNED)
    finished = {TrialState.COMPLETE, TrialState.PRUNED}
    if sweep.is_search:
        retried = {n for t in trials for n in t.system_attrs.get(schema.SYS_RETRY_HISTORY, [])}
        done = sum(1 for t in trials if t.state in finished)
        failed = sum(1 for t in trials if t.state == TrialState.FAIL and t.number not in retried)
        return Progress(sweep.expected(), done, running, waiting, failed, pruned)
    current = {c.cell_id for c in sweep.resolved_cells()}
    states: dict[tuple[str, int], set[TrialState]] = {}
    for t in trials:
        cid, seed = t.user_attrs.get(schema.ATTR_CELL), t.user_attrs.get(schema.ATTR_SEED)
        if cid in current and seed in sweep.seeds:
            states.setdefault((cid, seed), set()).add(t.state)
    done = sum(1 for s in states.values() if s & finished)
    failed = sum(1 for s in states.values() if s == {TrialState.FAIL})
    return Progress(sweep.expected(), done, running, waiting, failed, pruned)


def results(sweep: Sweep) -> pd.DataFrame:
    """One row per trial: the ``schema.COLUMNS``, one column per varying dotted config key
    (a search: one per space key), one per metric key, from Optuna's user attrs."""
    rows = optuna_rows(_trials(sweep), sweep.name)
    cells = sweep.cells()
    if not sweep.is_search:
        return results_frame(rows, cells)
    assert sweep.spec.search is not None
    frame = results_frame(rows, cells, keys=list(sweep.spec.search.space))
    frame[schema.COL_STALE] = False  # a search's cells are its trials' points
    return frame


def _current(frame: pd.DataFrame, metric: str) -> pd.DataFrame:
    """The COMPLETE trials of the current cells that have the objective metric."""
    if metric not in frame.columns:
        return frame.iloc[0:0]
    ok = frame[(frame[schema.COL_STATE] == "COMPLETE") & ~frame[schema.COL_STALE].astype(bool)]
    return ok[ok[metric].notna()]


def cell_results(sweep: Sweep) -> pd.DataFrame:
    """One row per cell with a COMPLETE trial, in the table's order: its label and cell id,
    ``n`` (the seeds done) and ``seeds``, and for every metric ``m`` its mean over the seeds
    (column ``m``), its sample standard deviation (``m:std``, NaN for one seed) and its value
    per seed (``m:seeds``, a dict seed -> value)."""
    import pandas as pd

    frame = results(sweep)
    ok = _current(frame, sweep.spec.objective.metric)
    metrics = [c for c in frame.columns if "/" in c and pd.api.types.is_numeric_dtype(frame[c])]
    refs = sweep.cells()
    order = {c.cell_id: i for i, c in enumerate(refs)}
    labels = {c.cell_id: c.label for c in refs}  # a reused cell's trials hold its old label
    rows = []
    for cell, group in ok.groupby(schema.COL_CELL, sort=False):
        group = group.sort_values(schema.COL_SEED)
        row: dict[str, object] = {
            schema.COL_LABEL: labels.get(str(cell), group[schema.COL_LABEL].iloc[0]),
            schema.COL_CELL: cell,
            "n": len(group),
            "seeds": [int(s) for s in group[schema.COL_SEED]],
        }
        for m in metrics:
            values = group[m]
            row[m] = float(values.mean())
            row[f"{m}:std"] = float(values.std(ddof=1)) if len(values) > 1 else float("nan")
            row[f"{m}:seeds"] = dict(zip(row["seeds"], map(float, values), strict=True))  # type: ignore[call-overload]
        rows.append(row)
    out = pd.DataFrame(rows)
    if out.empty:
        return out
    out["_order"] = [order.get(c, len(order)) for c in out[schema.COL_CELL]]
    return out.sort_values("_order", kind="stable").drop(columns="_order").reset_index(drop=True)


def best_cell(sweep: Sweep) -> pd.Series | None:
    """The ``cell_results`` row with the best mean objective (the table's bold row), or
    None before any trial is COMPLETE."""
    cells = cell_results(sweep)
    metric = sweep.spec.objective.metric
    if cells.empty or metric not in cells.columns:
        return None
    index = cells[metric].idxmin() if sweep.direction == "minimize" else cells[metric].idxmax()
    return cells.loc[index]


def best(sweep: Sweep) -> pd.Series | None:
    """The results row of the best COMPLETE, current trial by the objective, or None."""
    frame = results(sweep)
    metric = sweep.spec.objective.metric
    if metric not in frame.columns:
        return None
    complete = frame[schema.COL_STATE] == "COMPLETE"
    ok = frame[complete & ~frame[schema.COL_STALE].astype(bool)]
    ok = ok[ok[metric].notna()]
    if ok.empty:
        return None
    index = ok[metric].idxmin() if sweep.direction == "minimize" else ok[metric].idxmax()
    return ok.loc[index]


def list_studies(url: str) -> list[StudyInfo]:
    """Every study in the storage at ``url`` with its trials per state; [] when none exists."""
    if not storage_exists(url):
        return []
    rdb = open_storage(url, heartbeat_interval=None, grace_period=None, max_retry=None)
    out = []
    for frozen in rdb.get_all_studies():
        trials = rdb.get_all_trials(study_storage_id(frozen), deepcopy=False)
        out.append(
            StudyInfo(
                name=frozen.study_name,
                profile=frozen.user_attrs.get(schema.STUDY_PROFILE),
                spec_hash=frozen.user_attrs.get(schema.STUDY_SPEC_HASH),
                counts=_counts(trials),
                recorded=has_record(frozen),
            )
        )
    return sorted(out, key=lambda s: s.name)
