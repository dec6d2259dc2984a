"""The options of a sweep, declared once, and the record a study keeps of them.

``SweepOptions`` is what a user adds to a spec for one sweep: where it lives (storage,
tracking, runs folder), how its trials are watched (heartbeat, grace, retries), what a trial
runs (the objective) and the ``--set``/``--data-root`` overrides of every cell. The defaults
below are the only ones: ``Sweep``, the storage and every ``cops-sweep`` command read them
from here (the CLI builds its shared options from this dataclass's fields).

``StudyRecord`` is what the coordinator writes on the study at enqueue, so that a worker
joins by the study's name alone (``cops-sweep worker --study NAME``, ``Sweep.from_study``):
the spec's full text (not its path: a user's own spec need not be copied to every node), the
profile, the user's overrides (data roots absolute), the watch settings, the objective, the
folder the sweep was enqueued from (relative ``data.root`` paths are resolved against it) and
the tracking URI when it holds no secret. A password is never written: a URI with one is
recorded without it, and the worker takes the credentials from its own environment
(``~/.pgpass``, ``MLFLOW_TRACKING_USERNAME``/``PASSWORD``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any
from urllib.parse import parse_qsl, urlsplit

if TYPE_CHECKING:
    from cops.sweep.cells import UserOverrides

__all__ = [
    "DEFAULT_GRACE_PERIOD",
    "DEFAULT_HEARTBEAT_INTERVAL",
    "DEFAULT_MAX_RETRY",
    "DEFAULT_OBJECTIVE",
    "RECORD_KEY",
    "RECORD_VERSION",
    "StudyRecord",
    "SweepOptions",
    "flag",
    "recordable_uri",
]

#: Seconds between heartbeats of a running trial, and before a silent one is failed and
#: re-queued. The grace period must outlast anything that starves the heartbeat thread (a
#: long checkpoint write, a data load holding the GIL).
DEFAULT_HEARTBEAT_INTERVAL = 30
DEFAULT_GRACE_PERIOD = 120
#: Re-queues of one trial after its worker died (heartbeat stale), before it stays FAIL.
DEFAULT_MAX_RETRY = 3
DEFAULT_OBJECTIVE = "fit"

#: The study system attr that holds the record (a system attr: optuna-dashboard lists every
#: user attr, and a spec's text is no line of a table).
RECORD_KEY = "cops:sweep"
#: Bumped when ``StudyRecord``'s fields change meaning; a worker refuses a newer record.
RECORD_VERSION = 1

#: Query parameters that carry a credential: a URI with one is not recorded at all.
_SECRET_QUERY = ("password", "passwd", "pwd", "token", "secret", "key", "sig", "signature")


def flag(name: str, *, help: str, short: str | None = None, **extra: Any) -> dict[str, Any]:
    """A field's command-line flag, as ``field(metadata=...)``: the CLI builds every sweep
    command's shared options from these (``cops.cli._options``). ``help`` may name the field's
    ``{default}``; ``extra`` are ``typer.Option``'s keywords (``envvar``, ``min``)."""
    return {"flag": name, "short": short, "help": help, **extra}


@dataclass(frozen=True)
class SweepOptions:
    """Everything a sweep takes besides its spec; each field has its one default here, and
    its command-line flag in its metadata (a new option is one field).

    Attributes:
        profile: the spec's profile; None is ``paper``.
        storage: the Optuna storage URL; None is ``$COPS_STORAGE`` or
            ``sqlite:///<runs dir>/optuna.db``.
        tracking_uri: the MLflow tracking URI; None is ``$MLFLOW_TRACKING_URI`` or
            ``sqlite:///<runs dir>/mlflow.db``.
        runs_dir: databases, checkpoints, logs and tables; None is ``$COPS_RUNS_DIR`` or
            ``cops-runs``.
        heartbeat_interval: seconds between a running trial's heartbeats (None: none).
        grace_period: seconds of silence before a running trial is failed and re-queued.
        max_retry: re-queues of a trial whose worker died, before it stays FAIL.
        objective: what a trial runs: ``fit`` (train) or ``trivial`` (no training).
        trial_seconds: the trivial objective's seconds per trial.
        overrides: the user's ``--set`` and ``--data-root`` for every cell (None: none).
            Part of the study's identity: with any, the study is ``<spec>@<profile>+<hash>``.
    """

    profile: str | None = field(
        default=None,
        metadata=flag("--profile", short="-p", help="Profile of the spec (default: paper)."),
    )
    storage: str | None = field(
        default=None,
        metadata=flag(
            "--storage",
            envvar="COPS_STORAGE",
            help="Optuna storage URL (default: `sqlite:///<runs dir>/optuna.db`).",
        ),
    )
    tracking_uri: str | None = field(
        default=None,
        metadata=flag(
            "--tracking-uri",
            envvar="MLFLOW_TRACKING_URI",
            help="MLflow tracking URI (default: the study's, else "
            "`sqlite:///<runs dir>/mlflow.db`).",
        ),
    )
    runs_dir: Path | None = field(
        default=None,
        metadata=flag(
            "--runs-dir",
            envvar="COPS_RUNS_DIR",
            help="Folder of databases, checkpoints and logs (default: cops-runs).",
        ),
    )
    heartbeat_interval: int | None = field(
        default=DEFAULT_HEARTBEAT_INTERVAL,
        metadata=flag(
            "--heartbeat-interval",
            envvar="COPS_HEARTBEAT_INTERVAL",
            min=1,
            help="Seconds between heartbeats of a running trial (default: {default}).",
        ),
    )
    grace_period: int | None = field(
        default=DEFAULT_GRACE_PERIOD,
        metadata=flag(
            "--grace-period",
            envvar="COPS_GRACE_PERIOD",
            min=1,
            help="Seconds of silence before a running trial is failed and re-queued "
            "(default: {default}).",
        ),
    )
    max_retry: int | None = field(
        default=DEFAULT_MAX_RETRY,
        metadata=flag(
            "--max-retry",
            min=0,
            help="Re-queues of a trial whose worker died (default: {default}).",
        ),
    )
    objective: str = field(
        default=DEFAULT_OBJECTIVE,
        metadata=flag(
            "--objective",
            help="What a trial runs: fit (train), or trivial (no training; for load tests) "
            "(default: {default}).",
        ),
    )
    trial_seconds: float = field(
        default=0.0,
        metadata=flag(
            "--trial-seconds",
            min=0.0,
            help="trivial objective: seconds per trial (default: {default}).",
        ),
    )
    # Two flags, --data-root and --set, which the CLI parses into one UserOverrides; None is
    # none (this module is a leaf the CLI's --help reads: it builds no config model).
    overrides: UserOverrides | None = None

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))


def recordable_uri(uri: str) -> str | None:
    """``uri`` as a study may record it: without its password, or None when a query
    parameter carries a credential (a token) that cannot be stripped safely."""
    parts = urlsplit(uri)
    if any(k.lower() in _SECRET_QUERY for k, _ in parse_qsl(parts.query)):
        return None
    if parts.password is None:
        return uri
    host = parts.hostname or ""
    if parts.port is not None:
        host = f"{host}:{parts.port}"
    user = f"{parts.username}@" if parts.username else ""
    return parts._replace(netloc=user + host).geturl()


@dataclass(frozen=True)
class StudyRecord:
    """What a study records of its sweep at enqueue (``cops.sweep.options``'s docstring)."""

    spec_text: str
    spec_hash: str
    profile: str
    workdir: str
    set: dict[str, Any] = field(default_factory=dict)
    data_roots: dict[str, str] = field(default_factory=dict)
    heartbeat_interval: int | None = DEFAULT_HEARTBEAT_INTERVAL
    grace_period: int | None = DEFAULT_GRACE_PERIOD
    max_retry: int | None = DEFAULT_MAX_RETRY
    objective: str = DEFAULT_OBJECTIVE
    trial_seconds: float = 0.0
    tracking_uri: str | None = None
    version: int = RECORD_VERSION

    @property
    def overrides(self) -> UserOverrides:
        # deferred: the config models (pydantic) stay out of this leaf.
        from cops.sweep.cells import UserOverrides

        return UserOverrides(set=dict(self.set), data_roots=dict(self.data_roots))

    def options(
        self, *, storage: str | None, tracking_uri: str | None, runs_dir: Path | None
    ) -> SweepOptions:
        """The ``SweepOptions`` this record was written from, on this host's stores."""
        return SweepOptions(
            profile=self.profile,
            storage=storage,
            tracking_uri=tracking_uri,
            runs_dir=runs_dir,
            heartbeat_interval=self.heartbeat_interval,
            grace_period=self.grace_period,
            max_retry=self.max_retry,
            objective=self.objective,
            trial_seconds=self.trial_seconds,
            overrides=self.overrides,
        )

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, value: Any, *, study: str) -> StudyRecord:
        """The record stored on ``study``; ``ValueError`` naming the field when it is not one
        this version of cops can read."""
        if not isinstance(value, dict):
            raise ValueError(f"study {study}: its sweep record is not a mapping")
        version = value.get("version")
        if not isinstance(version, int) or version > RECORD_VERSION:
            raise ValueError(
                f"study {study}: its sweep record has version {version!r}; this cops reads "
                f"version {RECORD_VERSION} (upgrade cops on this host)"
            )
        known = {f.name for f in fields(cls)}
        missing = sorted({"spec_text", "spec_hash", "profile", "workdir"} - set(value))
        if missing:
            raise ValueError(f"study {study}: its sweep record lacks {', '.join(missing)}")
        return cls(**{k: v for k, v in value.items() if k in known})
