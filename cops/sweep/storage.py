"""Where studies live: Optuna's RDB storage on SQLite (one host) or PostgreSQL (many).

``open_storage(url)`` returns an ``RDBStorage`` with the heartbeat on, stale trials that
include a claim that never wrote a heartbeat (older than the grace period), the stale-trial
callback that re-queues idempotently (``RequeueStale``: no copy while a WAITING, RUNNING,
COMPLETE or PRUNED one exists, checked under the study's ``queue_lock``) and, per backend:

- **SQLite**: Optuna claims a WAITING trial by reading its state and then writing RUNNING in
  one session; it relies on ``SELECT ... FOR UPDATE``, which SQLite ignores, and pysqlite
  only takes the write lock at the first write, so two processes can both read WAITING and
  both "win" the same trial (measured: 11 duplicate claims of 300 with three processes).
  Every transaction therefore starts with ``BEGIN IMMEDIATE`` (SQLAlchemy's recipe for
  serializable SQLite), which takes the write lock up front: read-then-write becomes atomic
  across processes, for the claim, the stale-trial reaper and everything else. The file is
  put in WAL mode with ``synchronous=NORMAL``: readers (optuna-dashboard) no longer block
  writers, and a commit stops costing an fsync (4x fewer milliseconds per trial here; a power
  cut may lose the last commits, never the file). SQLite is for one host only; using it
  from several hosts (or over NFS) gets a warning.
- **PostgreSQL** (``postgresql+psycopg://``): ``FOR UPDATE`` works; ``pool_pre_ping`` keeps
  idle connections that a firewall, a proxy or ``pg_terminate_backend`` dropped from failing a
  trial (the next checkout reconnects). Each connection names its process
  (``application_name = cops-sweep <host>:<pid>``, seen in ``pg_stat_activity``) and gives up
  connecting after 10 s instead of libpq's forever. Keep the password out of the URL: libpq
  reads ``PGPASSWORD`` or ``~/.pgpass``, so ``postgresql+psycopg://cops@db/optuna`` is enough.

A connection that drops *during* a query surfaces as an ``OperationalError``;
``retry_transient`` re-runs such a call a few times with backoff (``is_transient`` says which
errors are worth it: lost connections, "database is locked", an unreachable tracking server).
"""

from __future__ import annotations

import contextlib
import functools
import json
import logging
import os
import socket
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from cops import schema
from cops._util import file_lock, mask_url, sqlite_path
from cops.errors import StorageError
from cops.sweep._faults import fault_point
from cops.sweep.options import (
    DEFAULT_GRACE_PERIOD,
    DEFAULT_HEARTBEAT_INTERVAL,
    DEFAULT_MAX_RETRY,
    RECORD_KEY,
    StudyRecord,
)

if TYPE_CHECKING:
    import optuna
    from optuna.storages._heartbeat import BaseHeartbeat
    from optuna.study._frozen import FrozenStudy

__all__ = [
    "DEFAULT_GRACE_PERIOD",
    "DEFAULT_HEARTBEAT_INTERVAL",
    "DEFAULT_MAX_RETRY",
    "RequeueStale",
    "cancel_if_duplicate",
    "check_storage_url",
    "default_runs_dir",
    "default_storage_url",
    "has_copy",
    "has_live_copy",
    "heartbeat_storage",
    "is_transient",
    "open_storage",
    "queue_lock",
    "register_host",
    "requeue",
    "retry_transient",
    "storage_exists",
]

T = TypeVar("T")

log = logging.getLogger(__name__)

_SQLITE_TIMEOUT_S = 60.0
_CONNECT_TIMEOUT_S = 10  # libpq waits forever for an unreachable host by default
_NETWORK_FS = {"nfs", "nfs4", "cifs", "smb3", "smbfs", "fuse.sshfs", "9p", "lustre", "gpfs"}


def default_runs_dir() -> Path:
    """``$COPS_RUNS_DIR`` or ``cops-runs`` under the working directory."""
    return Path(os.environ.get("COPS_RUNS_DIR") or "cops-runs")


def default_storage_url(runs_dir: Path | None = None) -> str:
    """``$COPS_STORAGE`` or ``sqlite:///<runs dir>/optuna.db``."""
    env = os.environ.get("COPS_STORAGE")
    if env:
        return env
    return f"sqlite:///{(runs_dir or default_runs_dir()) / 'optuna.db'}"


def storage_exists(url: str) -> bool:
    """False only for a SQLite file that does not exist yet (read-only commands create none)."""
    path = sqlite_path(url)
    return path is None or path.exists()


def _engine_kwargs(url: str) -> dict[str, Any]:
    if url.startswith("sqlite:"):
        # isolation_level=None stops pysqlite's own deferred BEGIN; _begin_immediate issues
        # the real one.
        return {"connect_args": {"timeout": _SQLITE_TIMEOUT_S, "isolation_level": None}}
    if url.startswith("postgresql"):
        from sqlalchemy.engine import make_url

        connect: dict[str, Any] = {}
        query = make_url(url).query
        if "application_name" not in query:
            connect["application_name"] = application_name()
        if "connect_timeout" not in query:
            connect["connect_timeout"] = _CONNECT_TIMEOUT_S
        return {"pool_pre_ping": True, "pool_recycle": 1800, "connect_args": connect}
    if url.startswith("mysql"):
        return {"pool_pre_ping": True, "pool_recycle": 1800}
    return {}


def application_name() -> str:
    """``cops-sweep <host>:<pid>``: how this process's database sessions are named."""
    return f"cops-sweep {socket.gethostname()}:{os.getpid()}"[:63]  # PostgreSQL keeps 63 bytes


# Errors that a retry can outlive: a dropped or refused connection (the database or the tracking
# server restarting, pg_terminate_backend, a failover), a lock timeout. Matched by name along
# the exception's cause chain, so that the wrapped forms (Optuna's StorageInternalError around
# SQLAlchemy's OperationalError, MlflowException around requests' ConnectionError) count too.
_TRANSIENT = {
    ("sqlalchemy.exc", "OperationalError"),
    ("sqlalchemy.exc", "DisconnectionError"),
    ("sqlalchemy.exc", "InterfaceError"),
    ("psycopg", "OperationalError"),
    ("psycopg.errors", "AdminShutdown"),
    ("psycopg.errors", "ConnectionException"),
    ("requests.exceptions", "ConnectionError"),
    ("requests.exceptions", "Timeout"),
    ("requests.exceptions", "ChunkedEncodingError"),
    ("urllib3.exceptions", "MaxRetryError"),
    ("urllib3.exceptions", "ProtocolError"),
}


def is_transient(exc: BaseException) -> bool:
    """True when ``exc`` (or an exception in its cause chain) is a lost or refused connection
    or a lock timeout, which a retry may outlive; False for anything else."""
    seen: set[int] = set()
    current: BaseException | None = exc
    while current is not None and id(current) not in seen:
        seen.add(id(current))
        if isinstance(current, ConnectionError | TimeoutError):
            return True
        for klass in type(current).__mro__:
            if (klass.__module__, klass.__name__) in _TRANSIENT:
                return True
        current = current.__cause__ or current.__context__
    return False


def retry_transient(
    call: Callable[[], T],
    *,
    what: str,
    attempts: int = 8,
    delay: float = 0.25,
    max_delay: float = 5.0,
) -> T:
    """``call()``, re-run after a transient error (``is_transient``) with exponential backoff.

    About 20 s in all by default: long enough for a dropped connection to be replaced or a
    database to fail over, short enough that a dead one is reported. Other errors, and the
    last transient one, propagate. Only for calls that are safe to repeat; Optuna's state
    changes are (a repeated claim or finish is refused, not doubled).
    """
    for attempt in range(1, attempts + 1):
        try:
            return call()
        except Exception as exc:
            if attempt == attempts or not is_transient(exc):
                raise
            log.warning(
                "%s: %s; retrying (%d/%d): %s",
                what,
                type(exc).__name__,
                attempt,
                attempts - 1,
                mask_url(" ".join(str(exc).split())[:200]),
            )
            time.sleep(min(max_delay, delay * 2 ** (attempt - 1)))
    raise AssertionError("unreachable")  # pragma: no cover


def check_storage_url(url: str) -> None:
    """Raise ``StorageError`` unless ``url`` is a SQLite, PostgreSQL or MySQL URL."""
    if not url.startswith(("sqlite:", "postgresql", "mysql")):
        raise StorageError(
            f"{mask_url(url)!r}: expected sqlite:///PATH or postgresql+psycopg://USER@HOST/DB",
            field="storage",
        )


def _begin_immediate(conn: Any) -> None:
    conn.exec_driver_sql("BEGIN IMMEDIATE")


def _sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
    dbapi_connection.execute("PRAGMA journal_mode=WAL")  # persistent; a no-op once set
    dbapi_connection.execute("PRAGMA synchronous=NORMAL")


def open_storage(
    url: str,
    *,
    heartbeat_interval: int | None = DEFAULT_HEARTBEAT_INTERVAL,
    grace_period: int | None = DEFAULT_GRACE_PERIOD,
    max_retry: int | None = DEFAULT_MAX_RETRY,
    create: bool = True,
) -> optuna.storages.RDBStorage:
    """An Optuna RDB storage for ``url`` with heartbeat, stale-trial retry and safe claims.

    ``create=False`` refuses to create a missing SQLite file (read-only commands). Raises
    ``StorageError`` (one line, password masked) when the URL cannot be opened.
    """
    check_storage_url(url)
    path = sqlite_path(url)
    if path is not None:
        if not create and not path.exists():
            raise StorageError(f"{path}: no such database", field="storage")
        path.parent.mkdir(parents=True, exist_ok=True)
        _warn_if_network_fs(path)
    # After the checks: a refused URL does not pay for importing Optuna (and numpy).
    import optuna
    import sqlalchemy

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        callback = RequeueStale(max_retry) if heartbeat_interval is not None else None
        try:
            lock = (
                file_lock(path.with_name(path.name + ".lock"))
                if path is not None
                else contextlib.nullcontext()
            )
            with lock:  # two processes creating the same fresh SQLite file race on its tables
                storage = _storage_class()(
                    url,
                    engine_kwargs=_engine_kwargs(url),
                    heartbeat_interval=heartbeat_interval,
                    grace_period=grace_period,
                    heartbeat_stale_trial_callback=callback,
                )
        except (sqlalchemy.exc.SQLAlchemyError, ImportError, ValueError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise StorageError(f"cannot open {mask_url(url)}: {first}", field="storage") from None
    if path is not None:
        sqlalchemy.event.listen(storage.engine, "connect", _sqlite_pragmas)
        sqlalchemy.event.listen(storage.engine, "begin", _begin_immediate)
        storage.engine.dispose()  # reconnect, so that every pooled connection has the pragmas
    return storage


def register_host(study: optuna.Study, url: str) -> None:
    """Record this host on the study and warn when a SQLite study is shared by several."""
    host = socket.gethostname()
    key = f"{schema.STUDY_HOST_PREFIX}{host}"
    attrs = study.user_attrs
    if key not in attrs:
        study.set_user_attr(key, os.getpid())
        attrs = {**attrs, key: os.getpid()}
    prefix = schema.STUDY_HOST_PREFIX
    hosts = sorted(k.removeprefix(prefix) for k in attrs if k.startswith(prefix))
    if sqlite_path(url) is not None and len(hosts) > 1:
        log.warning(
            "study %s on SQLite is used from several hosts (%s): SQLite locking is not safe "
            "across machines; use postgresql+psycopg:// instead",
            study.study_name,
            ", ".join(hosts),
        )


def _warn_if_network_fs(path: Path) -> None:
    try:
        mounts = Path("/proc/mounts").read_text().splitlines()
    except OSError:
        return
    target = str(path.resolve().parent)
    best, fstype = "", ""
    for line in mounts:
        parts = line.split()
        if len(parts) < 3 or len(parts[1]) <= len(best):
            continue
        if target == parts[1] or target.startswith(parts[1].rstrip("/") + "/"):
            best, fstype = parts[1], parts[2]
    if fstype in _NETWORK_FS:
        log.warning(
            "%s is on a network file system (%s): SQLite locking is unreliable there; use "
            "postgresql+psycopg:// for workers on several hosts",
            path,
            fstype,
        )


# -- Optuna's private names: this module is the only one that touches them ---------------------
# A claim must be a conditional state change on one trial (``set_trial_state_values`` refuses a
# finished trial), which Optuna exposes only on the storage, by trial id.


def study_storage(study: optuna.Study) -> optuna.storages.BaseStorage:
    """The storage a study reads and writes through."""
    return study._storage


def heartbeat_storage(study: optuna.Study) -> BaseHeartbeat:
    """The study's storage as the heartbeat recorder it is (every storage cops opens is)."""
    from optuna.storages._heartbeat import BaseHeartbeat

    storage = study._storage
    if not isinstance(storage, BaseHeartbeat):
        raise StorageError(f"{type(storage).__name__} records no heartbeats", field="storage")
    return storage


def trial_storage_id(trial: optuna.trial.FrozenTrial) -> int:
    """The storage's id of a trial (unique across studies; ``number`` is per study)."""
    return int(trial._trial_id)


def study_storage_id(study: FrozenStudy) -> int:
    """The storage's id of a study summary from ``get_all_studies``."""
    return int(study._study_id)


def try_claim(storage: optuna.storages.BaseStorage, trial: int) -> bool:
    """Move trial id ``trial`` from WAITING to RUNNING; False when another process won it."""
    from optuna.exceptions import UpdateFinishedTrialError
    from optuna.trial import TrialState

    try:
        return bool(storage.set_trial_state_values(trial, state=TrialState.RUNNING))
    except UpdateFinishedTrialError:
        return False


def cancel_waiting(study: optuna.Study, trial: optuna.trial.FrozenTrial, why: str) -> bool:
    """FAIL a WAITING trial with ``error = why``, claiming it first so no worker starts it."""
    from optuna.trial import TrialState

    storage = study_storage(study)
    if not try_claim(storage, trial_storage_id(trial)):
        return False
    storage.set_trial_user_attr(trial_storage_id(trial), schema.ATTR_ERROR, why)
    storage.set_trial_state_values(trial_storage_id(trial), state=TrialState.FAIL)
    return True


# -- No orphaned claims ---------------------------------------------------------------------------
# Optuna reaps a RUNNING trial only once its heartbeat goes stale, and skips one that has no
# heartbeat at all: a worker killed between its claim and its first heartbeat (milliseconds, but
# preemptions and OOM kills land there) would leave a trial that is never reaped, and a sweep
# that never finishes. The storage cops opens also calls such a trial stale once its start is
# older than the grace period. ``datetime_start`` is the claiming host's clock (Optuna stores it
# as naive UTC), compared with the reaping host's: hosts must keep NTP time (a skew of more
# than the grace period would reap a claim in its first milliseconds).


# Rows per upsert statement: 3 bound values each, under SQLite's oldest limit of 999.
_UPSERT_ROWS = 300


@functools.cache
def _storage_class() -> type[optuna.storages.RDBStorage]:
    import optuna
    from optuna.storages._rdb import models
    from optuna.storages._rdb.storage import _create_scoped_session
    from optuna.trial import TrialState

    class _RDBStorage(optuna.storages.RDBStorage):
        """Optuna's RDB storage, whose stale trials include a claim that never beat."""

        def _get_stale_trial_ids(self, study_id: int) -> list[int]:
            stale = super()._get_stale_trial_ids(study_id)
            assert self.heartbeat_interval is not None
            grace = self.grace_period or 2 * self.heartbeat_interval
            now = datetime.now(UTC).replace(tzinfo=None)  # as Optuna stores it
            cutoff = now - timedelta(seconds=grace)
            trial = models.TrialModel
            with _create_scoped_session(self.scoped_session, True) as session:
                never_beat = (
                    session.query(trial.trial_id)
                    .filter(trial.study_id == study_id)
                    .filter(trial.state == TrialState.RUNNING)
                    .filter(trial._datetime_start_utc < cutoff)
                    .filter(~trial.heartbeats.any())
                    .all()
                )
            return stale + [row[0] for row in never_beat if row[0] not in stale]

        def set_trial_user_attrs(self, trial_id: int, attrs: Mapping[str, Any]) -> None:
            """Every attr in one transaction and, on SQLite and PostgreSQL, one upsert
            statement (``set_trial_user_attr`` commits each: a finished trial's ~30 result
            attrs were ~30 commits, then ~30 statements)."""
            if not attrs:
                return
            with _create_scoped_session(self.scoped_session, True) as session:
                self._upsert_attrs(session, models.TrialUserAttributeModel, trial_id, attrs)

        def _set_trial_attr_without_commit(
            self,
            session: Any,
            model_cls: type[models.TrialUserAttributeModel | models.TrialSystemAttributeModel],
            trial_id: int,
            key: str,
            value: Any,
        ) -> None:
            """Optuna's, through ``_upsert_attrs``: an attr of a trial the session already
            holds (each of an enqueued trial's ~8 attrs) costs no query for the trial."""
            self._upsert_attrs(session, model_cls, trial_id, {key: value})

        def _upsert_attrs(
            self,
            session: Any,
            model_cls: type[models.TrialUserAttributeModel | models.TrialSystemAttributeModel],
            trial_id: int,
            attrs: Mapping[str, Any],
        ) -> None:
            rows: list[dict[str, Any]] = [
                {"trial_id": trial_id, "key": key, "value_json": json.dumps(value)}
                for key, value in attrs.items()
            ]  # a value JSON cannot hold raises here, before anything is written
            # The identity map first (``find_or_raise_by_id`` queries every time).
            trial = session.get(models.TrialModel, trial_id)
            if trial is None:
                raise KeyError(models.NOT_FOUND_MSG)
            self.check_trial_is_updatable(trial_id, trial.state)
            _upsert(session, model_cls, trial, rows, self.engine.name)

    return _RDBStorage


def _upsert(
    session: Any, model_cls: Any, trial: Any, rows: list[dict[str, Any]], dialect: str
) -> None:
    """Insert or update a trial's attr ``rows`` (``trial_id``, ``key``, ``value_json``) in
    ``model_cls``'s table: multi-row upserts on SQLite and PostgreSQL, one upsert a row on
    MySQL, Optuna's read-then-write elsewhere."""
    from sqlalchemy.dialects import mysql, postgresql, sqlite

    if dialect == "mysql":
        for row in rows:
            insert = mysql.insert(model_cls).values(**row)
            session.execute(insert.on_duplicate_key_update(value_json=insert.inserted.value_json))
        return
    if dialect not in ("sqlite", "postgresql"):
        for row in rows:
            attr = model_cls.find_by_trial_and_key(trial, row["key"], session)
            if attr is None:
                session.add(model_cls(**row))
            else:
                attr.value_json = row["value_json"]
        return
    module = sqlite if dialect == "sqlite" else postgresql
    for i in range(0, len(rows), _UPSERT_ROWS):
        insert = module.insert(model_cls).values(rows[i : i + _UPSERT_ROWS])
        session.execute(
            insert.on_conflict_do_update(
                index_elements=[model_cls.trial_id, model_cls.key],
                set_={"value_json": insert.excluded.value_json},
            )
        )


def set_user_attrs(
    storage: optuna.storages.BaseStorage, trial_id: int, attrs: Mapping[str, Any]
) -> None:
    """Set a running trial's user attrs, in one transaction on cops's own RDB storage."""
    backend = getattr(storage, "_backend", storage)  # under Optuna's cache, cops's RDB class
    batch = getattr(backend, "set_trial_user_attrs", None)
    if batch is not None:
        batch(trial_id, attrs)
        return
    for key, value in attrs.items():  # another storage (in-memory, journal): one by one
        storage.set_trial_user_attr(trial_id, key, value)


# -- Idempotent re-queues -------------------------------------------------------------------------
# A re-queue (a stale trial's, an interrupted one's, a failed cell's) checks, while it holds the
# study's queue lock, that no WAITING, RUNNING, COMPLETE or PRUNED copy of the cell x seed (a
# search trial: of its lineage) exists before it adds one. A retry after a reply lost past the
# commit finds the copy and adds nothing. The lock: PostgreSQL's session advisory lock (released
# by the server when the holder dies), a file lock beside a SQLite file (one host), none on
# MySQL. A duplicate that still slips through (a lock lost with its connection) is cancelled by
# the worker that claims it (``cancel_if_duplicate``).

_LIVE = ("WAITING", "RUNNING", "COMPLETE", "PRUNED")
_DONE = ("RUNNING", "COMPLETE", "PRUNED")
_LOCK_SPACE = 0x636F7073  # "cops": the advisory locks' key space, above the study id


def _rdb(study: optuna.Study) -> optuna.storages.RDBStorage:
    storage: Any = study._storage
    return storage._backend if hasattr(storage, "_backend") else storage


@contextlib.contextmanager
def queue_lock(study: optuna.Study) -> Iterator[None]:
    """Hold the study's queue lock: enqueues, re-queues and duplicate checks run one at a time."""
    import sqlalchemy

    engine = _rdb(study).engine
    path = sqlite_path(engine.url.render_as_string(hide_password=False))
    if path is not None:
        with file_lock(path.with_name(path.name + ".queue.lock")):
            yield
        return
    if engine.dialect.name != "postgresql":
        yield
        return
    key = (_LOCK_SPACE << 31) + study._study_id
    with engine.connect() as conn:
        conn.execute(sqlalchemy.text("SELECT pg_advisory_lock(:k)"), {"k": key})
        conn.commit()
        try:
            yield
        finally:
            # A connection cut meanwhile took the lock with it.
            with contextlib.suppress(sqlalchemy.exc.SQLAlchemyError):
                conn.execute(sqlalchemy.text("SELECT pg_advisory_unlock(:k)"), {"k": key})
                conn.commit()


def _identity(trial: optuna.trial.FrozenTrial) -> tuple[Any, Any] | None:
    cell, seed = trial.user_attrs.get(schema.ATTR_CELL), trial.user_attrs.get(schema.ATTR_SEED)
    return None if cell is None or seed is None else (cell, seed)


def _lineage(trial: optuna.trial.FrozenTrial) -> set[int]:
    return {*trial.system_attrs.get(schema.SYS_RETRY_HISTORY, []), trial.number}


def requeue(
    study: optuna.Study, failed: optuna.trial.FrozenTrial, *, max_retry: int | None
) -> bool:
    """Queue a WAITING copy of the FAIL'ed trial ``failed`` (same params, user attrs and
    lineage), unless it ran out of retries or a live copy exists; whether one was added."""
    import optuna
    from optuna.trial import TrialState

    history = [*failed.system_attrs.get(schema.SYS_RETRY_HISTORY, []), failed.number]
    if max_retry is not None and max_retry < len(history):
        return False
    search = study.user_attrs.get(schema.STUDY_MODE) == "search"
    identity = None if search else _identity(failed)
    with queue_lock(study):
        for t in study.get_trials(deepcopy=False):
            if t.number == failed.number or t.state.name not in _LIVE:
                continue
            if (identity is not None and _identity(t) == identity) or failed.number in _lineage(t):
                return False
        study.add_trial(
            optuna.create_trial(
                state=TrialState.WAITING,
                params=failed.params,
                distributions=failed.distributions,
                user_attrs=failed.user_attrs,
                system_attrs={
                    **failed.system_attrs,
                    schema.SYS_FAILED_TRIAL: history[0],
                    schema.SYS_RETRY_HISTORY: history,
                },
            )
        )
    fault_point("requeued", engine=_rdb(study).engine)
    return True


class RequeueStale:
    """The storage's stale-trial callback: ``requeue`` each trial failed as stale (retried
    here, since ``fail_stale_trials`` would not call it again for a trial it already failed)."""

    def __init__(self, max_retry: int | None) -> None:
        self.max_retry = max_retry

    def __call__(self, study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        retry_transient(
            lambda: requeue(study, trial, max_retry=self.max_retry), what="re-queue stale trial"
        )


def has_copy(
    trials: Sequence[optuna.trial.FrozenTrial],
    trial: optuna.trial.FrozenTrial,
    states: Sequence[str] | None = None,
) -> bool:
    """Whether another of ``trials`` (in one of ``states``: default any) has ``trial``'s
    cell x seed."""
    identity = _identity(trial)
    return identity is not None and any(
        t.number != trial.number
        and (states is None or t.state.name in states)
        and _identity(t) == identity
        for t in trials
    )


def has_live_copy(
    trials: Sequence[optuna.trial.FrozenTrial], trial: optuna.trial.FrozenTrial
) -> bool:
    """Whether another of ``trials`` is a live (WAITING, RUNNING, COMPLETE, PRUNED) copy of
    ``trial``'s cell x seed."""
    return has_copy(trials, trial, _LIVE)


def cancel_if_duplicate(study: optuna.Study, trial_id: int) -> str | None:
    """FAIL the claimed grid trial ``trial_id`` when its cell x seed is already COMPLETE or
    PRUNED, or RUNNING in another trial; the reason recorded as its error, or None.

    Under the queue lock, so that of two copies claimed at once exactly one goes on.
    """
    from optuna.trial import TrialState

    storage = study_storage(study)
    with queue_lock(study):
        mine = storage.get_trial(trial_id)
        identity = _identity(mine)
        if identity is None:
            return None
        for t in study.get_trials(deepcopy=False):
            if t.number != mine.number and t.state.name in _DONE and _identity(t) == identity:
                why = (
                    f"duplicate: cell {identity[0]} seed {identity[1]} is already "
                    f"{t.state.name} as trial {t.number}"
                )
                storage.set_trial_user_attr(trial_id, schema.ATTR_ERROR, why)
                storage.set_trial_state_values(trial_id, state=TrialState.FAIL)
                return why
    return None


def write_record(study: optuna.Study, record: StudyRecord) -> None:
    """Store the sweep's record on ``study`` (a study system attr), unless it is unchanged."""
    storage, study_id = study._storage, study._study_id
    value = record.to_json()
    if storage.get_study_system_attrs(study_id).get(RECORD_KEY) != value:
        storage.set_study_system_attr(study_id, RECORD_KEY, value)


def read_record(storage: optuna.storages.BaseStorage, name: str) -> StudyRecord | None:
    """The record of study ``name`` (None: a study enqueued before cops recorded one);
    ``StorageError`` when there is no such study or the record cannot be read."""
    try:
        study_id = storage.get_study_id_from_name(name)
    except KeyError:
        raise StorageError(f"no study {name!r} in this storage", field="study") from None
    value = storage.get_study_system_attrs(study_id).get(RECORD_KEY)
    if value is None:
        return None
    try:
        return StudyRecord.from_json(value, study=name)
    except (TypeError, ValueError) as exc:
        raise StorageError(str(exc), field="study") from None


def has_record(study: FrozenStudy) -> bool:
    """Whether a study summary from ``get_all_studies`` carries a sweep record."""
    return RECORD_KEY in study.system_attrs
