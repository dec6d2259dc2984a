"""Read a study's runs into a results frame (``cops.sweep.schema``), from MLflow or Optuna.

Both readers give the same frame for the same sweep: one row per trial run, the
``schema.COLUMNS``, one column per config key that varies over ``cells`` (values from the
cells' resolved configs), and one column per metric key (``test/night/rmse``), sorted.

* ``read_mlflow_runs``: the study's experiment, trial runs found with ``search_runs`` filtered
  on ``tags.cops.study`` and ``tags.cops.role``, page by page (``max_results`` +
  ``page_token``): one query per page, never one per run.
* ``read_optuna_runs``: the trials' user attrs (``cell``, ``label``, ``seed``, ``config_hash``,
  ``run_id``, ``error``, ``metrics``), written by the sweep's workers: no tracking server needed.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

from cops.config import ConfigError
from cops.sweep import schema
from cops.sweep.schema import CellRef

if TYPE_CHECKING:
    import optuna
    import pandas as pd

__all__ = ["SOURCES", "read_mlflow_runs", "read_optuna_runs", "varying_keys"]

SOURCES: tuple[str, ...] = ("mlflow", "optuna")

#: MLflow run status -> Optuna state, for runs whose ``cops.state`` tag is absent or stuck at
#: RUNNING after the run ended (a worker killed before it could retag the run).
_STATUS_STATE = {
    "FINISHED": "COMPLETE",
    "FAILED": "FAIL",
    "KILLED": "FAIL",
    "RUNNING": "RUNNING",
    "SCHEDULED": "WAITING",
}

#: Runs per ``search_runs`` page; MLflow's SQL store answers up to 50,000 per page.
PAGE_SIZE = 1000


def varying_keys(cells: Sequence[CellRef]) -> list[str]:
    """The dotted config keys whose value differs between ``cells``, in config order."""
    if not cells:
        return []
    keys = list(cells[0].config)
    seen = set(keys)
    for cell in cells[1:]:
        keys += [k for k in cell.config if k not in seen]
        seen.update(cell.config)
    first = cells[0].config
    return [k for k in keys if any(repr(c.config.get(k)) != repr(first.get(k)) for c in cells)]


def _int(value: Any) -> int | None:
    try:
        if value is None or (isinstance(value, float) and math.isnan(value)):
            return None
        return int(value)
    except (TypeError, ValueError):
        return None


def _frame(rows: Iterable[dict[str, Any]], cells: Sequence[CellRef]) -> pd.DataFrame:
    """Rows with schema columns + metrics -> the results frame, config columns from cells."""
    import pandas as pd

    rows = list(rows)
    keys = varying_keys(cells)
    by_id = {c.cell_id: c.config for c in cells}
    metric_keys = sorted({k for r in rows for k in r if "/" in k})
    for row in rows:
        config = by_id.get(row[schema.COL_CELL], {})
        row[schema.COL_STALE] = bool(cells) and row[schema.COL_CELL] not in by_id
        for key in keys:
            row[key] = config.get(key)
    columns = [*schema.COLUMNS, *keys, *metric_keys]
    frame = pd.DataFrame(rows, columns=columns)
    # Sorted by trial number (then run id) so both sources list runs in the same order.
    order = [schema.COL_TRIAL, schema.COL_RUN_ID]
    frame = frame.sort_values(order, kind="stable", na_position="last").reset_index(drop=True)
    for name in (schema.COL_TRIAL, schema.COL_SEED):
        frame[name] = frame[name].astype("Int64")
    for key in metric_keys:
        frame[key] = frame[key].astype(float)
    return frame


def read_mlflow_runs(
    tracking_uri: str,
    study: str,
    *,
    cells: Sequence[CellRef] = (),
    page_size: int = PAGE_SIZE,
) -> pd.DataFrame:
    """The trial runs of ``study`` (``<spec>@<profile>``) in the MLflow store at ``tracking_uri``.

    The study's experiment is the one named ``study`` (``cops.sweep.tracking``); a store
    without it gives an empty frame. Each run's metrics are their last logged values.
    """
    from mlflow.entities import ViewType
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=tracking_uri)
    try:
        experiment = client.get_experiment_by_name(study)
    except MlflowException as exc:
        raise ConfigError(f"tracking-uri: cannot read {tracking_uri!r} ({exc.message})") from None
    rows: list[dict[str, Any]] = []
    if experiment is not None:
        quoted = study.replace("'", "\\'")
        query = f"tags.`{schema.TAG_STUDY}` = '{quoted}' and tags.`{schema.TAG_ROLE}` = 'trial'"
        token: str | None = None
        while True:
            page = client.search_runs(
                [experiment.experiment_id],
                filter_string=query,
                run_view_type=ViewType.ACTIVE_ONLY,
                max_results=page_size,
                page_token=token,
            )
            for run in page:
                rows.append(_mlflow_row(run))
            token = page.token
            if not token:
                break
    return _frame(rows, cells)


def _mlflow_row(run: Any) -> dict[str, Any]:
    tags: Mapping[str, str] = run.data.tags
    status = run.info.status
    state = tags.get(schema.TAG_STATE) or _STATUS_STATE.get(status, "FAIL")
    if state == "RUNNING" and status in ("FAILED", "KILLED"):
        state = "FAIL"  # the run ended, its tag was never updated
    row: dict[str, Any] = {
        schema.COL_STUDY: tags.get(schema.TAG_STUDY),
        schema.COL_TRIAL: _int(tags.get(schema.TAG_TRIAL)),
        schema.COL_STATE: state,
        schema.COL_LABEL: tags.get(schema.TAG_LABEL),
        schema.COL_CELL: tags.get(schema.TAG_CELL),
        schema.COL_SEED: _int(tags.get(schema.TAG_SEED)),
        schema.COL_CONFIG_HASH: tags.get(schema.TAG_CONFIG_HASH),
        schema.COL_RUN_ID: run.info.run_id,
        schema.COL_ERROR: tags.get("cops.error"),
    }
    row.update(run.data.metrics)
    return row


def read_optuna_runs(
    storage: str | optuna.storages.BaseStorage,
    study: str,
    *,
    cells: Sequence[CellRef] = (),
) -> pd.DataFrame:
    """The trials of ``study`` in an Optuna storage, from their user attrs.

    Raises:
        ConfigError: the storage holds no study of that name (names the ones it has).
    """
    import optuna

    try:
        loaded = optuna.load_study(study_name=study, storage=storage)
    except KeyError:
        names = optuna.get_all_study_names(storage=storage)
        raise ConfigError(
            f"storage: no study {study!r} (studies there: {sorted(names) or 'none'}); "
            "run the sweep first"
        ) from None
    rows = []
    for trial in loaded.get_trials(deepcopy=False):
        attrs = trial.user_attrs
        row: dict[str, Any] = {
            schema.COL_STUDY: attrs.get("study", study),
            schema.COL_TRIAL: trial.number,
            schema.COL_STATE: trial.state.name,
            schema.COL_LABEL: attrs.get("label"),
            schema.COL_CELL: attrs.get("cell"),
            schema.COL_SEED: _int(attrs.get("seed", trial.params.get("seed"))),
            schema.COL_CONFIG_HASH: attrs.get("config_hash"),
            schema.COL_RUN_ID: attrs.get("run_id"),
            schema.COL_ERROR: attrs.get("error"),
        }
        for key, value in (attrs.get("metrics") or {}).items():
            row[key] = float(value)
        rows.append(row)
    return _frame(rows, cells)
