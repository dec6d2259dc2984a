"""MLflow tracking of a sweep: one experiment per study, a parent run, a child run per trial.

Runs are created by ``cops`` through ``MlflowClient`` with explicit ids (never the fluent,
process-global API) and handed to Lightning's ``MLFlowLogger(run_id=..., tracking_uri=...)``.
The default store is ``sqlite:///<runs dir>/mlflow.db`` with artifacts in
``<runs dir>/mlartifacts/``; the ``./mlruns`` file store is never used (MLflow 3.13+ refuses
it, and Lightning falls back to it when no URI is given).

Every child run carries the ``cops.*`` tags of ``cops.schema``; its state tag
(``cops.state``) is Optuna's, because Lightning finalizes a pruned run as FAILED: a pruned
trial ends FINISHED here with ``cops.state=PRUNED``.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
import sqlite3
import subprocess
import time
from collections.abc import Collection, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cops import schema
from cops._util import file_lock, mask_url, sqlite_path
from cops.errors import TrackingError
from cops.sweep.storage import default_runs_dir

if TYPE_CHECKING:
    from mlflow.entities import Run
    from mlflow.tracking import MlflowClient

__all__ = [
    "RUN_STATUS",
    "Relocation",
    "Tracker",
    "axis_params",
    "default_tracking_uri",
    "git_sha",
    "open_client",
    "relocate_artifacts",
    "source_tags",
]

#: MLflow run status for each final Optuna state (PRUNED is a normal end, not a failure).
RUN_STATUS = {"COMPLETE": "FINISHED", "PRUNED": "FINISHED", "FAIL": "FAILED"}

log = logging.getLogger(__name__)

_PARAM_BATCH = 100  # MLflow's LogBatch limit for params
_METRIC_BATCH = 1000
_TAG_LIMIT = 1000  # characters kept of a tag value such as an error message


def default_tracking_uri(runs_dir: Path | None = None) -> str:
    """``$MLFLOW_TRACKING_URI`` or ``sqlite:///<runs dir>/mlflow.db``."""
    env = os.environ.get("MLFLOW_TRACKING_URI")
    if env:
        return env
    return f"sqlite:///{(runs_dir or default_runs_dir()) / 'mlflow.db'}"


@functools.cache
def git_sha() -> str:
    """The commit of the cops source tree that runs (``unknown`` outside a git checkout)."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 and out.stdout.strip() else "unknown"


def source_tags() -> dict[str, str]:
    """MLflow's standard tags for a run ``cops`` creates: the commit, the program, the user.

    MLflow's fluent API sets them from ``sys.argv``; runs created through ``MlflowClient``
    get none unless they are given, and the UI's overview then shows no source or commit.
    """
    import getpass

    try:
        user = getpass.getuser()
    except (KeyError, OSError):  # no login name (a container's numeric uid)
        user = "unknown"
    return {
        schema.MLFLOW_GIT_COMMIT: git_sha(),
        schema.MLFLOW_SOURCE_NAME: "cops-sweep",
        schema.MLFLOW_SOURCE_TYPE: "LOCAL",
        schema.MLFLOW_USER: user,
    }


def _default_note(tags: Mapping[str, Any]) -> str:
    label, seed = tags.get(schema.TAG_LABEL, "?"), tags.get(schema.TAG_SEED, "?")
    return f"**{label}**, seed {seed}, trial {tags.get(schema.TAG_TRIAL, '?')}"


def check_tracking_uri(uri: str) -> None:
    """Raise ``TrackingError`` for a URI ``cops`` does not log to (the ./mlruns file store)."""
    if uri.startswith("file:") or "://" not in uri or uri.rstrip("/").endswith("mlruns"):
        raise TrackingError(
            f"{mask_url(uri)!r}: the ./mlruns file store is not supported; "
            "use sqlite:///PATH/mlflow.db or http://HOST:PORT",
            field="tracking-uri",
        )
    if not uri.startswith(("sqlite:", "http:", "https:", "postgresql", "mysql", "databricks")):
        raise TrackingError(
            f"{mask_url(uri)!r}: expected sqlite:///PATH, http(s)://HOST:PORT or a database URL",
            field="tracking-uri",
        )


def _param_value(value: Any) -> str:
    # Exactly how Lightning's MLFlowLogger writes a param, so that a training loop logging the
    # same key never conflicts (MLflow params are immutable).
    return str(value)[:250]


def axis_names(keys: Sequence[str]) -> dict[str, str]:
    """Each config key's shortest dotted suffix that no other of ``keys`` ends with:
    ``loss.contrastive.n`` -> ``n``; ``loss.contrastive.enabled`` beside
    ``loss.scale_invariant.enabled`` -> ``contrastive.enabled`` and ``scale_invariant.enabled``."""
    parts = {key: key.split(".") for key in keys}
    out: dict[str, str] = {}
    for key, mine in parts.items():
        for n in range(1, len(mine) + 1):
            tail = mine[-n:]
            if not any(other != key and theirs[-n:] == tail for other, theirs in parts.items()):
                break
        out[key] = ".".join(tail)
    return out


def axis_params(keys: Sequence[str], flat: Mapping[str, Any]) -> dict[str, Any]:
    """A run's ``axis.<short name>`` params (``axis_names``): the values of the sweep's varied
    keys, under names short enough for MLflow's column headers, beside the full config."""
    return {
        f"{schema.PARAM_AXIS_PREFIX}{name}": flat.get(key) for key, name in axis_names(keys).items()
    }


_FAST_SQLITE: set[str] = set()


def _fast_sqlite(path: Path) -> None:
    """WAL mode and ``synchronous=NORMAL`` on the connections MLflow opens to ``path``.

    MLflow commits ~20 times per run it creates and finishes; with SQLite's default rollback
    journal each commit is an fsync (8 ms here), most of a trial's tracking cost. MLflow
    opens its engine itself, so this hooks the connect event of every SQLAlchemy engine in
    the process and acts only on connections to this one file.
    """
    target = os.path.realpath(path)
    if target in _FAST_SQLITE:
        return
    _FAST_SQLITE.add(target)
    import sqlite3

    from sqlalchemy import event
    from sqlalchemy.engine import Engine

    def on_connect(dbapi_connection: Any, _record: Any) -> None:
        if not isinstance(dbapi_connection, sqlite3.Connection):
            return
        row = dbapi_connection.execute("PRAGMA database_list").fetchone()
        if row is not None and row[2] and os.path.realpath(row[2]) == target:
            dbapi_connection.execute("PRAGMA journal_mode=WAL")
            dbapi_connection.execute("PRAGMA synchronous=NORMAL")

    event.listen(Engine, "connect", on_connect)


@dataclass(frozen=True)
class Relocation:
    """What ``relocate_artifacts`` rewrote: each experiment's old and new location."""

    store: Path
    moved: tuple[tuple[str, str, str], ...]  # (experiment, old location, new location)
    rows: int  # rows rewritten over every table

    def __str__(self) -> str:
        names = ", ".join(name for name, _, _ in self.moved)
        old = self.moved[0][1].rsplit("/", 1)[0]
        new = self.moved[0][2].rsplit("/", 1)[0]
        return (
            f"{self.store} was moved or copied: the artifacts of {len(self.moved)} "
            f"experiment(s) ({names}) now point at {new} (were {old}; {self.rows} rows)"
        )


#: Every column of MLflow's SQL schema that holds an artifact location, by table.
_LOCATION_COLUMNS = (
    ("experiments", "artifact_location"),
    ("runs", "artifact_uri"),
    ("logged_models", "artifact_location"),
    ("model_versions", "source"),
    ("model_versions", "storage_location"),
)
_RELOCATED: set[str] = set()


def relocate_artifacts(uri: str) -> Relocation | None:
    """Point a moved or copied SQLite store's experiments at the artifacts beside it.

    MLflow stores artifact locations as absolute ``file://`` URIs (it absolutises a relative
    one when the experiment is created), so a ``cops-runs/`` folder that was moved or copied
    would still show, serve and extend the artifacts of the old place. The layout is ``cops``'s
    own (``<store's folder>/mlartifacts/<experiment>``), so when an experiment of a study
    (tagged ``cops.study``) points elsewhere and its folder exists beside the store, every
    location under it (the experiment's, its runs', logged models' and registered versions')
    is rewritten to that folder, in one transaction under the store's lock. A store copied
    without its ``mlartifacts/`` keeps pointing at the original. Checked once per process and
    file; idempotent, so any number of processes may run it.
    """
    path = sqlite_path(uri)
    if path is None or not path.is_file():
        return None
    key = os.path.realpath(path)
    if key in _RELOCATED:
        return None
    with open(key, "rb") as head:  # refused before any lock file is made beside it
        magic = head.read(16)
    try:
        if magic and magic != b"SQLite format 3\x00":
            raise sqlite3.DatabaseError("file is not a database")
        moved, rows = _relocate(uri, Path(key))
    except sqlite3.DatabaseError as exc:
        raise TrackingError(
            f"{path}: not a readable MLflow SQLite store ({exc})", field="tracking-uri"
        ) from None
    _RELOCATED.add(key)
    if not moved:
        return None
    _forget_artifact_repos()
    relocation = Relocation(Path(key), moved, rows)
    log.info("%s", relocation)
    return relocation


def _relocate(uri: str, path: Path) -> tuple[tuple[tuple[str, str, str], ...], int]:
    root = path.parent / "mlartifacts"
    with _sqlite_lock(uri), contextlib.closing(sqlite3.connect(path, timeout=60)) as db:
        tables = {row[0] for row in db.execute("SELECT name FROM sqlite_master")}
        if not {"experiments", "experiment_tags"} <= tables:
            return (), 0  # a fresh store: MLflow has not created its tables yet
        studies = db.execute(
            "SELECT e.name, e.artifact_location FROM experiments e JOIN experiment_tags t "
            "ON t.experiment_id = e.experiment_id AND t.key = ?",
            (schema.TAG_STUDY,),
        ).fetchall()
        moved = tuple(
            (name, old, (root / name).as_uri())
            for name, old in studies
            if old and old != (root / name).as_uri() and (root / name).is_dir()
        )
        rows = 0
        with db:  # one transaction: all of it or none
            for _, old, new in moved:
                for table, column in _LOCATION_COLUMNS:
                    if table not in tables:
                        continue
                    cursor = db.execute(
                        f"UPDATE {table} SET {column} = ? || substr({column}, ?) "
                        f"WHERE {column} = ? OR substr({column}, 1, ?) = ?",
                        (new, len(old) + 1, old, len(old) + 1, old + "/"),
                    )
                    rows += cursor.rowcount
    return moved, rows


def _forget_artifact_repos() -> None:
    """Drop MLflow's process-wide cache of artifact repositories, keyed by run id alone: a
    run this process touched before the rewrite would still be written at its old place."""
    try:
        from mlflow.tracking._tracking_service import utils
    except ImportError:  # a version without the cache
        return
    cache = getattr(utils, "_artifact_repos_cache", None)
    if cache is not None:
        cache.clear()


def open_client(uri: str) -> MlflowClient:
    """An ``MlflowClient`` on ``uri``, after ``relocate_artifacts`` for a SQLite store."""
    from mlflow.tracking import MlflowClient

    relocate_artifacts(uri)
    return MlflowClient(tracking_uri=uri)


@contextlib.contextmanager
def _sqlite_lock(uri: str) -> Iterator[None]:
    path = sqlite_path(uri)
    if path is None:
        yield
        return
    with file_lock(path.with_name(path.name + ".lock")):
        yield


def _credentials_to_env(uri: str) -> str:
    """``http://user:pass@host`` -> ``http://host``, with the credentials moved to
    ``MLFLOW_TRACKING_USERNAME`` / ``MLFLOW_TRACKING_PASSWORD`` (MLflow's own way to pass
    them), so that no URL this process hands on (to Lightning, to messages) holds a password.

    MLflow also prints every finished run's URL on stdout for a tracking server; that print
    is switched off (``MLFLOW_SUPPRESS_PRINTING_URL_TO_STDOUT``): two lines per trial are
    noise in a worker's log, and the URL is the server's as given.
    """
    os.environ.setdefault("MLFLOW_SUPPRESS_PRINTING_URL_TO_STDOUT", "true")
    if not uri.startswith(("http:", "https:")):
        return uri
    from urllib.parse import unquote, urlsplit, urlunsplit

    parts = urlsplit(uri)
    if parts.username is None and parts.password is None:
        return uri
    if parts.username is not None:
        os.environ["MLFLOW_TRACKING_USERNAME"] = unquote(parts.username)
    if parts.password is not None:
        os.environ["MLFLOW_TRACKING_PASSWORD"] = unquote(parts.password)
    host = parts.netloc.rsplit("@", 1)[1]
    return urlunsplit((parts.scheme, host, parts.path, parts.query, parts.fragment))


def _parent_run_id(client: MlflowClient, experiment_id: str) -> str | None:
    """The study's parent run in its experiment: the first run tagged ``cops.role=study``."""
    runs = client.search_runs(
        [experiment_id],
        filter_string=f"tags.`{schema.TAG_ROLE}` = '{schema.ROLE_STUDY}'",
        max_results=1,
        order_by=["attributes.start_time ASC"],
    )
    return str(runs[0].info.run_id) if runs else None


def _raise_if_refused(exc: Exception, uri: str) -> None:
    """A ``TrackingError`` (one line, no password) for a server's 401 or 403, before any
    trial is claimed; other errors are left to the caller."""
    from mlflow.exceptions import MlflowException

    if not isinstance(exc, MlflowException):
        return
    code = exc.get_http_status_code()
    if code not in (401, 403):
        return
    user = os.environ.get("MLFLOW_TRACKING_USERNAME")
    who = f"user {user!r}" if user else "no credentials"
    raise TrackingError(
        f"{mask_url(uri)} refused {who} (HTTP {code}): set MLFLOW_TRACKING_USERNAME and "
        "MLFLOW_TRACKING_PASSWORD to a user of its basic auth with access to the experiments",
        field="tracking-uri",
    ) from None


class Tracker:
    """The MLflow side of one study, through an ``MlflowClient`` bound to ``uri``."""

    def __init__(self, uri: str, *, study: str, profile: str) -> None:
        check_tracking_uri(uri)
        self.uri = _credentials_to_env(uri)
        self.study = study
        self.profile = profile
        self._client: MlflowClient | None = None
        self.experiment_id: str | None = None
        self.parent_run_id: str | None = None
        self._artifact_uris: dict[str, str] = {}  # run id -> artifact URI, of runs it made

    @property
    def client(self) -> MlflowClient:
        if self._client is None:
            from mlflow.tracking import MlflowClient

            path = sqlite_path(self.uri)
            if path is not None:
                _fast_sqlite(path)
                relocate_artifacts(self.uri)
            # The first client of a fresh SQLite store runs its migrations: two processes
            # doing that at once collide ("duplicate column"), hence the lock.
            with _sqlite_lock(self.uri):
                client = MlflowClient(tracking_uri=self.uri)
                try:
                    client.search_experiments(max_results=1)  # forces the store to initialise
                except Exception as exc:
                    _raise_if_refused(exc, self.uri)
                    raise
            self._client = client
        return self._client

    def artifact_location(self) -> str | None:
        path = sqlite_path(self.uri)
        if path is None:
            return None  # a tracking server decides where artifacts go
        return (path.resolve().parent / "mlartifacts" / self.study).as_uri()

    # -- study level ---------------------------------------------------------------------------

    def ensure_study(self, *, description: str = "", tags: Mapping[str, str] | None = None) -> str:
        """Create (or find) the study's experiment and parent run; returns the parent run id."""
        from mlflow.exceptions import MlflowException

        client = self.client
        with _sqlite_lock(self.uri):
            exp = client.get_experiment_by_name(self.study)
            if exp is None:
                try:
                    exp_id = client.create_experiment(
                        self.study,
                        artifact_location=self.artifact_location(),
                        tags={
                            schema.TAG_STUDY: self.study,
                            schema.TAG_PROFILE: self.profile,
                            schema.MLFLOW_NOTE: description,
                            schema.MLFLOW_EXPERIMENT_KIND: schema.EXPERIMENT_KIND_TRAINING,
                        },
                    )
                except MlflowException:  # created by another process meanwhile
                    exp = client.get_experiment_by_name(self.study)
                    if exp is None:
                        raise
                    exp_id = exp.experiment_id
            elif exp.lifecycle_stage == "deleted":
                raise TrackingError(
                    f"experiment {self.study!r} is deleted in {mask_url(self.uri)}; "
                    "restore it (mlflow experiments restore) or remove it for good",
                    field="tracking-uri",
                )
            else:
                exp_id = exp.experiment_id
            self.experiment_id = exp_id
            self.parent_run_id = _parent_run_id(client, exp_id)
            if self.parent_run_id is None:
                run = client.create_run(
                    exp_id,
                    run_name=self.study,
                    tags={
                        schema.TAG_ROLE: schema.ROLE_STUDY,
                        schema.TAG_STUDY: self.study,
                        schema.TAG_PROFILE: self.profile,
                        schema.TAG_GIT_SHA: git_sha(),
                        **source_tags(),
                        schema.MLFLOW_NOTE: description,
                        **(tags or {}),
                    },
                )
                self.parent_run_id = run.info.run_id
        return self.parent_run_id

    def find_study(self) -> bool:
        """Bind to the study's experiment and parent run if they exist; create nothing.

        False when the tracking store (a SQLite file) or the experiment does not exist.
        """
        path = sqlite_path(self.uri)
        if path is not None and not path.exists():
            return False
        exp = self.client.get_experiment_by_name(self.study)
        if exp is None or exp.lifecycle_stage != "active":
            return False
        self.experiment_id = exp.experiment_id
        self.parent_run_id = _parent_run_id(self.client, exp.experiment_id)
        return True

    def reachable(self, *, timeout: float = 5.0) -> bool:
        """False when a tracking server (http/https) does not answer ``/health`` in time.

        MLflow's client retries a refused connection for minutes; a read-only command checks
        this first so that it can go on without tracking instead of hanging.
        """
        if not self.uri.startswith(("http:", "https:")):
            return True
        import requests

        try:
            return bool(requests.get(self.uri.rstrip("/") + "/health", timeout=timeout).ok)
        except requests.RequestException:
            return False

    def trial_runs(self, *, running: bool = False) -> list[Run]:
        """The study's trial runs, every page; ``running``: only those MLflow still has
        RUNNING."""
        if self.experiment_id is None:
            return []
        out: list[Run] = []
        token: str | None = None
        query = f"tags.`{schema.TAG_ROLE}` = '{schema.ROLE_TRIAL}'"
        if running:
            query += " and attributes.status = 'RUNNING'"
        while True:
            page = self.client.search_runs(
                [self.experiment_id], filter_string=query, max_results=1000, page_token=token
            )
            out.extend(page)
            token = page.token
            if not token:
                return out

    def set_parent_status(self, status: str) -> None:
        if self.parent_run_id is None:
            return
        if status == "RUNNING":
            self.client.update_run(self.parent_run_id, status="RUNNING")
        else:
            self.client.set_terminated(self.parent_run_id, status=status)

    # -- trial level ---------------------------------------------------------------------------

    def start_trial(
        self,
        *,
        run_name: str,
        tags: Mapping[str, Any],
        params: Mapping[str, Any],
        note: str | None = None,
    ) -> str:
        """Create a child run with ``tags`` and the flattened config as params; its id.

        The run carries MLflow's standard source tags (``source_tags``) and ``note`` as its
        description (default: its label, seed and trial number; ``publish_tables`` rewrites
        it with the cell's overrides and the checkpoint its test metrics come from).
        """
        from mlflow.entities import Param

        if self.experiment_id is None or self.parent_run_id is None:
            self.ensure_study()
        assert self.experiment_id is not None and self.parent_run_id is not None
        all_tags = {
            schema.MLFLOW_PARENT_RUN_ID: self.parent_run_id,
            schema.TAG_ROLE: schema.ROLE_TRIAL,
            schema.TAG_STUDY: self.study,
            schema.TAG_PROFILE: self.profile,
            schema.TAG_STATE: "RUNNING",
            schema.TAG_GIT_SHA: git_sha(),
            **source_tags(),
            schema.MLFLOW_NOTE: note if note is not None else _default_note(tags),
            **{k: str(v) for k, v in tags.items()},
        }
        run = self.client.create_run(self.experiment_id, run_name=run_name, tags=all_tags)
        self._artifact_uris[run.info.run_id] = run.info.artifact_uri
        items = [Param(k, _param_value(v)) for k, v in params.items()]
        for i in range(0, len(items), _PARAM_BATCH):
            self.client.log_batch(run.info.run_id, params=items[i : i + _PARAM_BATCH])
        return str(run.info.run_id)

    def finish_trial(
        self,
        run_id: str,
        *,
        state: str,
        status: str | None = None,
        metrics: Mapping[str, float] | None = None,
        tags: Mapping[str, Any] | None = None,
        artifacts: Path | None = None,
        error: str | None = None,
        traceback_text: str | None = None,
        logged: Collection[str] | None = None,
        label: str | None = None,
    ) -> None:
        """Log the final metrics, the state tag and the artifacts; end the run.

        ``artifacts`` is a trial's checkpoint folder: its ``config.yaml`` and ``best.ckpt``
        are logged when present, and each ``panels/*.png`` as an MLflow image. ``state`` is
        the Optuna state; the run's status follows it (``RUN_STATUS``) unless ``status`` is
        given (KILLED for a trial a signal stopped). ``logged``: the metric keys the run
        already has (None: read from the run); ``label``: the run's label, which titles its
        panels (None: read too).
        """
        from mlflow.entities import Metric, RunTag

        client = self.client
        now = int(time.time() * 1000)
        # Training logged its metrics at their real steps; only what the run lacks is logged
        # here (a worker that lost the tracking server before the end, then reconcile), once.
        # Re-logging at step 0 drew every curve from its final value backwards.
        have = logged if logged is not None else client.get_run(run_id).data.metrics
        metric_items = [
            Metric(k, float(v), now, 0) for k, v in (metrics or {}).items() if k not in have
        ]
        tag_items = [RunTag(schema.TAG_STATE, state)]
        tag_items += [RunTag(k, str(v)) for k, v in (tags or {}).items()]
        if error:
            tag_items.append(RunTag(schema.TAG_ERROR, error[:_TAG_LIMIT]))
        client.log_batch(run_id, metrics=metric_items[:_METRIC_BATCH], tags=tag_items)
        for i in range(_METRIC_BATCH, len(metric_items), _METRIC_BATCH):
            client.log_batch(run_id, metrics=metric_items[i : i + _METRIC_BATCH])
        if traceback_text:
            client.log_text(run_id, traceback_text, "error.txt")
        if artifacts is not None:
            self._log_artifacts(run_id, artifacts, label)
        client.set_terminated(run_id, status=status or RUN_STATUS.get(state, "KILLED"))

    def _log_artifact(self, run_id: str, path: Path, artifact_path: str | None = None) -> None:
        """``client.log_artifact``, without its ``get_run`` for a run this tracker made."""
        uri = self._artifact_uris.get(run_id)
        if uri is None:
            self.client.log_artifact(run_id, str(path), artifact_path=artifact_path)
            return
        from mlflow.store.artifact.artifact_repository_registry import get_artifact_repository

        get_artifact_repository(uri, tracking_uri=self.uri).log_artifact(str(path), artifact_path)

    def _log_artifacts(self, run_id: str, folder: Path, label: str | None) -> None:
        client = self.client
        config = folder / "config.yaml"
        if config.is_file():
            self._log_artifact(run_id, config)
        best = folder / "best.ckpt"
        if best.is_file():
            self._log_artifact(run_id, best, "checkpoints")
        panels = folder / "panels"
        if panels.is_dir():
            if label is None:
                label = client.get_run(run_id).data.tags.get(schema.TAG_LABEL, "")
            for png in sorted(panels.glob("*.png")):  # stored once, as MLflow images
                self._log_panel_image(run_id, png, label)

    def _log_panel_image(self, run_id: str, png: Path, label: str) -> None:
        """A panel as an MLflow image under ``panel/<condition>`` at step 0, titled with the
        run's label: MLflow's image view lines up one key across the runs it compares."""
        import cv2
        import numpy as np

        # deferred: OpenCV, for the panels only.
        from cops.viz import titled

        panel = cv2.imread(str(png), cv2.IMREAD_COLOR)
        if panel is None:
            return
        rgb = np.ascontiguousarray(titled(panel, label)[..., ::-1])  # BGR -> RGB
        self.client.log_image(run_id, rgb, key=f"panel/{png.stem}", step=0)

    def mark(self, run_id: str, *, state: str, status: str, error: str | None = None) -> None:
        """Correct a run's end state (a pruned run Lightning marked FAILED, a dead worker's)."""
        from mlflow.entities import RunTag

        tags = [RunTag(schema.TAG_STATE, state)]
        if error:
            tags.append(RunTag(schema.TAG_ERROR, error[:_TAG_LIMIT]))
        self.client.log_batch(run_id, tags=tags)
        self.client.set_terminated(run_id, status=status)

    def run_status(self, run_id: str) -> str | None:
        from mlflow.exceptions import MlflowException

        try:
            return str(self.client.get_run(run_id).info.status)
        except MlflowException:
            return None
