"""Read a study's runs into a results frame (``cops.sweep.schema``), from MLflow or Optuna.

Both readers give the same frame for the same sweep: one row per trial run, the
``schema.COLUMNS``, one column per config key that varies over ``cells`` (values from the
cells' resolved configs), and one column per metric key (``test/night/rmse``), sorted.

* ``read_mlflow_runs``: the trial runs of the study's experiment, filtered on
  ``tags.cops.study`` and ``tags.cops.role``, never one request per run. Two ways, same frame
  (parity-tested): through the public API, ``search_runs`` page by page (``max_results`` +
  ``page_token``), for tracking servers; and, for a database store (``sqlite:``,
  ``postgresql:``, ``mysql:``), two set-based queries on MLflow's ``runs``, ``tags`` and
  ``latest_metrics`` tables that fetch only the ``cops.*`` tags and the metrics. The second
  exists because ``search_runs`` materialises every param of every run as an ORM object
  (about 3 s of CPU for 1,000 runs of 50 params; ``BENCHMARKS.md``); it falls back to the
  first, with a warning, if a query fails on a schema it does not know.
* ``read_optuna_runs``: the trials' user attrs (``cell``, ``label``, ``seed``, ``config_hash``,
  ``run_id``, ``error``, ``metrics``), written by the sweep's workers: no tracking server needed.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any, Literal

from cops import schema
from cops._util import mask_url, sqlite_path
from cops.errors import ConfigError
from cops.schema import CellRef

if TYPE_CHECKING:
    import optuna
    import pandas as pd

log = logging.getLogger(__name__)

__all__ = [
    "SOURCES",
    "optuna_rows",
    "read_mlflow_runs",
    "read_optuna_runs",
    "results_frame",
    "varying_keys",
]

_DATABASE_SCHEMES = ("sqlite", "postgresql", "mysql", "mssql")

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
    """The dotted config keys whose value differs between ``cells``, in first-seen order.

    Values compare as JSON, so ``true`` differs from ``1`` and ``60`` from ``60.0``, as they
    do in a cell's hash.
    """
    keys: dict[str, None] = {}
    for cell in cells:
        keys.update(dict.fromkeys(cell.config))

    def spelled(cell: CellRef, key: str) -> str:
        return json.dumps(cell.config.get(key), sort_keys=True, default=str)

    return [k for k in keys if len({spelled(c, k) for c in cells}) > 1]


def _int(value: Any) -> int | None:
    try:
        if value is None or (isinstance(value, float) and math.isnan(value)):
            return None
        return int(value)
    except (TypeError, ValueError):
        return None


def results_frame(
    rows: Iterable[dict[str, Any]],
    cells: Sequence[CellRef],
    *,
    keys: Sequence[str] | None = None,
) -> pd.DataFrame:
    """Rows with schema columns + metrics -> the results frame, config columns from ``cells``.

    Args:
        rows: one dict per run: the ``schema.COLUMNS`` (``stale`` is filled in here) and its
            metrics (``test/day/rmse``: every key with a ``/``).
        cells: the sweep's current cells; a row whose cell is not among them is stale.
        keys: the config columns; None = the keys that vary over ``cells``.
    """
    import pandas as pd

    rows = list(rows)
    keys = list(varying_keys(cells) if keys is None else keys)
    by_id = {c.cell_id: c.config for c in cells}
    metric_keys = sorted({k for r in rows for k in r if "/" in k})
    for row in rows:
        config = by_id.get(row[schema.COL_CELL], {})
        row[schema.COL_STALE] = bool(cells) and row[schema.COL_CELL] not in by_id
        for key in keys:
            row[key] = config.get(key)
    columns = [*schema.COLUMNS, *keys, *metric_keys]
    frame = pd.DataFrame(rows, columns=columns)
    for key in keys:  # keep 60 an int and null a None (the table's "-"), not NaN
        frame[key] = pd.Series([row.get(key) for row in rows], dtype=object)
    # Sorted by trial number (then run id) so both sources list runs in the same order.
    order = [schema.COL_TRIAL, schema.COL_RUN_ID]
    frame = frame.sort_values(order, kind="stable", na_position="last").reset_index(drop=True)
    for name in (schema.COL_TRIAL, schema.COL_SEED):
        frame[name] = frame[name].astype("Int64")
    for key in metric_keys:
        frame[key] = frame[key].astype(float)
    return frame


def _require_store(url: str, *, field: str, what: str) -> None:
    """Reading never creates a store: a SQLite file that does not exist is an error."""
    path = sqlite_path(url)
    if path is not None and not path.is_file():
        raise ConfigError(f"no {what} at {path}; run the sweep first", field=field)


def read_mlflow_runs(
    tracking_uri: str,
    study: str,
    *,
    cells: Sequence[CellRef] = (),
    page_size: int = PAGE_SIZE,
    method: Literal["auto", "api", "sql"] = "auto",
) -> pd.DataFrame:
    """The trial runs of ``study`` (``<spec>@<profile>``) in the MLflow store at ``tracking_uri``.

    The study's experiment is the one named ``study`` (``cops.sweep.tracking``); a store
    without it gives an empty frame. Metrics are each run's last logged values.

    Args:
        method: ``api`` = ``search_runs`` pages of ``page_size``; ``sql`` = the database's
            tables directly; ``auto`` = ``sql`` for a database URI, else ``api``.

    Raises:
        ConfigError: a SQLite store that does not exist, or one that cannot be read.
    """
    _require_store(tracking_uri, field="tracking-uri", what="MLflow store")
    scheme = tracking_uri.split(":", 1)[0].split("+", 1)[0]
    rows: list[dict[str, Any]] | None = None
    if method == "sql" or (method == "auto" and scheme in _DATABASE_SCHEMES):
        rows = _mlflow_sql_rows(tracking_uri, study, strict=method == "sql")
    if rows is None:
        rows = _mlflow_api_rows(tracking_uri, study, page_size=page_size)
    return results_frame(rows, cells)


def _mlflow_api_rows(tracking_uri: str, study: str, *, page_size: int) -> list[dict[str, Any]]:
    from mlflow.entities import ViewType
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=tracking_uri)
    try:
        experiment = client.get_experiment_by_name(study)
    except MlflowException as exc:
        masked = mask_url(tracking_uri)
        reason = str(exc.message).replace(tracking_uri, masked)
        raise ConfigError(f"cannot read {masked!r} ({reason})", field="tracking-uri") from None
    rows: list[dict[str, Any]] = []
    if experiment is None or experiment.lifecycle_stage != "active":
        return rows
    quoted = study.replace("'", "\\'")
    role = f"tags.`{schema.TAG_ROLE}` = '{schema.ROLE_TRIAL}'"
    query = f"tags.`{schema.TAG_STUDY}` = '{quoted}' and {role}"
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
            rows.append(
                _mlflow_row(run.info.run_id, run.info.status, run.data.tags, run.data.metrics)
            )
        token = page.token
        if not token:
            break
    return rows


# The runs of one study's trials: both queries select through it (bound :experiment, :study).
_TRIAL_RUNS = """
    SELECT r.run_uuid FROM runs r
    JOIN tags s ON s.run_uuid = r.run_uuid AND s.key = :tag_study AND s.value = :study
    JOIN tags o ON o.run_uuid = r.run_uuid AND o.key = :tag_role AND o.value = :role
    WHERE r.experiment_id = :experiment AND r.lifecycle_stage = 'active'
"""


def _mlflow_sql_rows(tracking_uri: str, study: str, *, strict: bool) -> list[dict[str, Any]] | None:
    """The rows from MLflow's tables in two queries; None (after a warning) if they fail."""
    import sqlalchemy as sa

    engine = sa.create_engine(tracking_uri)
    try:
        with engine.connect() as con:
            experiment = con.execute(
                sa.text(
                    "SELECT experiment_id FROM experiments "
                    "WHERE name = :name AND lifecycle_stage = 'active'"
                ),
                {"name": study},
            ).scalar()
            if experiment is None:
                return []
            bind = {
                "experiment": experiment,
                "study": study,
                "tag_study": schema.TAG_STUDY,
                "tag_role": schema.TAG_ROLE,
                "role": schema.ROLE_TRIAL,
            }
            runs = con.execute(
                sa.text(
                    f"SELECT r.run_uuid, r.status, t.key, t.value FROM runs r "
                    f"LEFT JOIN tags t ON t.run_uuid = r.run_uuid AND t.key LIKE 'cops.%' "
                    f"WHERE r.run_uuid IN ({_TRIAL_RUNS})"
                ),
                bind,
            ).all()
            metrics = con.execute(
                sa.text(
                    f"SELECT m.run_uuid, m.key, m.value, m.is_nan FROM latest_metrics m "
                    f"WHERE m.run_uuid IN ({_TRIAL_RUNS})"
                ),
                bind,
            ).all()
    except sa.exc.SQLAlchemyError as exc:
        first = str(exc).splitlines()[0]
        if strict or not sa.inspect(engine).has_table("experiments"):
            # Not an MLflow store at all: say so, rather than let MLflow initialise one in it.
            raise ConfigError(
                f"cannot read MLflow's tables ({first})", field="tracking-uri"
            ) from None
        log.warning(
            "reading MLflow's tables failed (%s); falling back to search_runs",
            type(exc).__name__,
        )
        return None
    finally:
        engine.dispose()
    status: dict[str, str] = {}
    tags: dict[str, dict[str, str]] = {}
    for run_id, run_status, key, value in runs:
        status[run_id] = run_status
        run_tags = tags.setdefault(run_id, {})
        if key is not None:
            run_tags[key] = value
    values: dict[str, dict[str, float]] = {run_id: {} for run_id in status}
    for run_id, key, value, is_nan in metrics:
        values.setdefault(run_id, {})[key] = math.nan if is_nan else float(value)
    return [_mlflow_row(r, status[r], tags[r], values[r]) for r in status]


def _mlflow_row(
    run_id: str, status: str, tags: Mapping[str, str], metrics: Mapping[str, float]
) -> dict[str, Any]:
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
        schema.COL_RUN_ID: run_id,
        schema.COL_ERROR: tags.get(schema.TAG_ERROR),
    }
    row.update(metrics)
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

    if isinstance(storage, str):
        _require_store(storage, field="storage", what="Optuna storage")
    try:
        loaded = optuna.load_study(study_name=study, storage=storage)
    except KeyError:
        names = optuna.get_all_study_names(storage=storage)
        raise ConfigError(
            f"no study {study!r} (studies there: {sorted(names) or 'none'}); run the sweep first",
            field="storage",
        ) from None
    return results_frame(optuna_rows(loaded.get_trials(deepcopy=False), study), cells)


def optuna_rows(trials: Iterable[optuna.trial.FrozenTrial], study: str) -> list[dict[str, Any]]:
    """One results row per Optuna trial, from the user attrs its sweep wrote."""
    rows = []
    for trial in trials:
        attrs = trial.user_attrs
        row: dict[str, Any] = {
            schema.COL_STUDY: attrs.get(schema.ATTR_STUDY, study),
            schema.COL_TRIAL: trial.number,
            schema.COL_STATE: trial.state.name,
            schema.COL_LABEL: attrs.get(schema.ATTR_LABEL),
            schema.COL_CELL: attrs.get(schema.ATTR_CELL),
            schema.COL_SEED: _int(attrs.get(schema.ATTR_SEED, trial.params.get("seed"))),
            schema.COL_CONFIG_HASH: attrs.get(schema.ATTR_CONFIG_HASH),
            schema.COL_RUN_ID: attrs.get(schema.ATTR_RUN_ID),
            schema.COL_ERROR: attrs.get(schema.ATTR_ERROR),
        }
        row.update(schema.trial_metrics(attrs))
        rows.append(row)
    return rows
