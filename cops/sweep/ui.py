"""The two UIs over a sweep's stores on this host: ``mlflow ui`` and ``optuna-dashboard``.

``cops-sweep ui`` starts both as child processes on one host address (loopback by default:
neither has a login), waits until each answers, and stops both when it is stopped or when
either exits. Before MLflow's starts, a SQLite tracking store that was moved or copied has its
artifact locations pointed at the ``mlartifacts/`` beside it (``relocate_artifacts``), so the
artifact views work wherever ``cops-runs/`` now is. A tracking server (``http(s)://``) is
already a UI: it is named, not started. Each server's output goes to a log file in the runs
folder, whose last lines are quoted if it fails.

**Links that work wherever the UIs are.** The optuna-dashboard notes that ``publish`` writes
link to MLflow's UI, which answers on another port (or another host) than the dashboard. So
every such link starts with one base URL (``link_base``): ``--mlflow-ui-url`` /
``COPS_MLFLOW_UI_URL`` when given (a proxy, a remote host), else a tracking server's own
address, else where this command serves ``mlflow ui``. On start, ``point_notes`` rewrites the
links of every note cops wrote in the storage to that base, once: a study whose notes already
use it costs one read. Publishing later keeps the base the notes have (``notes_base``).
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from cops import schema
from cops._util import mask_url, sqlite_path
from cops.errors import ConfigError, TrackingError
from cops.sweep._optuna import relink_notes
from cops.sweep.storage import check_storage_url, open_storage
from cops.sweep.tracking import check_tracking_uri, relocate_artifacts

__all__ = [
    "MLFLOW_UI_DEFAULT",
    "MLFLOW_UI_URL_ENV",
    "UI",
    "check_ui_url",
    "interrupt_on_sigterm",
    "link_base",
    "notes_base",
    "point_notes",
    "start_uis",
    "starting",
    "stop",
    "wait_ready",
    "watch",
]

_LOG_TAIL = 5  # lines of a failed server's log quoted in the error

#: The address browsers reach MLflow's UI at, when it is not where this host serves it.
MLFLOW_UI_URL_ENV = "COPS_MLFLOW_UI_URL"
#: MLflow's switch for the job runner its server starts (``mlflow.environment_variables``).
JOB_EXECUTION_ENV = "MLFLOW_SERVER_ENABLE_JOB_EXECUTION"
#: Where ``mlflow ui`` serves by default: the links' base before any ``cops-sweep ui`` ran.
MLFLOW_UI_DEFAULT = f"http://127.0.0.1:{schema.MLFLOW_UI_PORT}"


@dataclass
class UI:
    """One UI: where it answers, and its process when this host runs it."""

    name: str
    url: str
    health: str = ""
    proc: subprocess.Popen[bytes] | None = None
    log: Path | None = None
    output: IO[bytes] | None = field(default=None, repr=False)  # the log, open for the process

    def failure(self) -> str:
        """One line: how the process ended and the last lines of its log."""
        code = self.proc.returncode if self.proc is not None else None
        tail = ""
        if self.log is not None and self.log.is_file():
            lines = [ln for ln in self.log.read_text(errors="replace").splitlines() if ln.strip()]
            tail = " | ".join(lines[-_LOG_TAIL:])
        return f"{self.name} exited with {code} (log {self.log}): {tail or 'no output'}"


def check_ui_url(url: str, *, field: str = "mlflow-ui-url") -> str:
    """``url`` as a links' base, ``http(s)://HOST[:PORT][/PATH]`` without a trailing slash.

    ``ConfigError`` naming ``field`` for anything else: another scheme, no host, a query or
    fragment (a link appends ``/#/experiments/...``), or a password (it would be written
    into every note)."""
    parts = urllib.parse.urlsplit(url.strip())
    flag = f"--mlflow-ui-url or {MLFLOW_UI_URL_ENV}"
    try:
        _ = parts.port  # raises for a port that is not a number in 0-65535
        well_formed = parts.scheme in ("http", "https") and bool(parts.hostname)
    except ValueError:
        well_formed = False
    if not well_formed or parts.query or parts.fragment:
        raise ConfigError(
            f"{url!r}: expected http(s)://HOST[:PORT][/PATH], the address browsers reach "
            f"MLflow's UI at ({flag})",
            field=field,
        )
    if parts.password is not None:
        raise ConfigError(
            f"{mask_url(url)!r}: a password would be written into every note; give the "
            f"address without it ({flag})",
            field=field,
        )
    return urllib.parse.urlunsplit(parts).rstrip("/")


def _without_credentials(url: str) -> str:
    parts = urllib.parse.urlsplit(url)
    host = parts.netloc.rpartition("@")[2]
    return urllib.parse.urlunsplit((parts.scheme, host, parts.path, "", "")).rstrip("/")


def _is_server(tracking_uri: str) -> bool:
    return tracking_uri.startswith(("http:", "https:"))


def link_base(tracking_uri: str, *, host: str, port: int, url: str | None = None) -> str:
    """The base of the notes' MLflow links for a UI served on ``host:port``: ``url``
    (``--mlflow-ui-url``) when given, else a tracking server's address, else
    ``http://host:port`` (a wildcard host by this machine's name)."""
    if url:
        return check_ui_url(url)
    if _is_server(tracking_uri):
        return _without_credentials(tracking_uri)
    if host in ("0.0.0.0", "::", ""):
        host = socket.gethostname()
    return f"http://[{host}]:{port}" if ":" in host else f"http://{host}:{port}"


def notes_base(tracking_uri: str, *, recorded: str | None = None) -> str:
    """The base of the links ``publish`` writes: ``COPS_MLFLOW_UI_URL``, else the one the
    study's notes have (``recorded``: what the last ``cops-sweep ui`` served), else a tracking
    server's address, else ``mlflow ui``'s default."""
    env = os.environ.get(MLFLOW_UI_URL_ENV, "").strip()
    if env:
        return check_ui_url(env, field=MLFLOW_UI_URL_ENV)
    if recorded:
        return recorded
    if _is_server(tracking_uri):
        return _without_credentials(tracking_uri)
    return MLFLOW_UI_DEFAULT


def point_notes(storage: str, base: str) -> int:
    """Point the MLflow links of every note cops wrote in ``storage`` at ``base``
    (``cops.sweep._optuna.relink_notes`` per study); the number of notes rewritten."""
    import optuna

    opened = open_storage(
        storage, heartbeat_interval=None, grace_period=None, max_retry=None, create=False
    )
    written = 0
    for frozen in opened.get_all_studies():
        study = optuna.load_study(
            study_name=frozen.study_name, storage=opened, sampler=optuna.samplers.RandomSampler()
        )
        written += relink_notes(study, base)
    return written


def _executable(name: str) -> str:
    """A console script of this environment (beside the interpreter), else one on PATH."""
    here = Path(sys.executable).parent / name
    if here.is_file():
        return str(here)
    found = shutil.which(name)
    if found is None:
        raise ConfigError(f"{name} is not installed in this environment (pip install {name})")
    return found


def _sqlite_file(url: str, what: str, flag: str) -> None:
    path = sqlite_path(url)
    if path is not None and not path.is_file():
        raise ConfigError(
            f"{path} does not exist: no sweep has written its {what} there; "
            f"pass the runs folder a sweep used (--runs-dir) or {flag}",
            field=flag.removeprefix("--"),
        )


def _check_port(host: str, port: int, flag: str) -> None:
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as probe:
        try:
            probe.bind((host, port))
        except OSError as exc:
            raise ConfigError(
                f"cannot listen on {host}:{port} ({exc.strerror}); pass another {flag}",
                field=flag.removeprefix("--"),
            ) from None


def start_uis(
    *,
    storage: str,
    tracking_uri: str,
    log_dir: Path,
    host: str = "127.0.0.1",
    mlflow_port: int = schema.MLFLOW_UI_PORT,
    dashboard_port: int = schema.DASHBOARD_PORT,
) -> list[UI]:
    """Start ``mlflow ui`` (for a database tracking store) and ``optuna-dashboard``.

    Raises ``ConfigError``/``TrackingError`` for a store that does not exist or a URL neither
    UI reads, before anything starts.
    """
    check_storage_url(storage)
    check_tracking_uri(tracking_uri)
    _sqlite_file(storage, "Optuna study", "--storage")
    served = not tracking_uri.startswith(("http:", "https:", "databricks"))
    if served:
        _sqlite_file(tracking_uri, "MLflow runs", "--tracking-uri")
        _check_port(host, mlflow_port, "--mlflow-port")
    _check_port(host, dashboard_port, "--dashboard-port")
    mlflow = _executable("mlflow") if served else ""
    dashboard = _executable("optuna-dashboard")
    relocate_artifacts(tracking_uri)
    log_dir.mkdir(parents=True, exist_ok=True)
    uis: list[UI] = []
    if served:
        url = f"http://{host}:{mlflow_port}"
        args = [mlflow, "ui", "--backend-store-uri", tracking_uri]
        store = sqlite_path(tracking_uri)
        if store is not None:
            # Whatever the UI itself creates (an experiment made by hand) lands beside the
            # store, not in ./mlartifacts of the folder the command ran from.
            artifacts = store.resolve().parent / "mlartifacts"
            args += ["--artifacts-destination", artifacts.as_uri()]
        args += ["--host", host, "--port", str(mlflow_port), "--workers", "1"]
        health = f"{url}/health"
        # MLflow's job runner (Huey consumers for its GenAI jobs, which cops uses none of)
        # starts beside the server and slows its start: off unless the user asks for it.
        env = {JOB_EXECUTION_ENV: "false", **os.environ}
        log = log_dir / "mlflow-ui.log"
        uis.append(_start("mlflow ui", _landing(url), health, args, log, env=env))
    else:
        uis.append(UI("MLflow (tracking server)", _landing(mask_url(tracking_uri).rstrip("/"))))
    url = f"http://{host}:{dashboard_port}"
    args = [dashboard, storage, "--host", host, "--port", str(dashboard_port)]
    try:
        uis.append(_start("optuna-dashboard", url, f"{url}/api/meta", args, log_dir / "dash.log"))
    except BaseException:
        stop(uis)
        raise
    return uis


def _landing(base: str) -> str:
    """MLflow's experiment list in its "Model training" view (a per-browser toggle that only a
    link's query selects; its default is the GenAI view)."""
    return f"{base}/#/experiments?{schema.MLFLOW_UI_TRAINING_VIEW}"


def _start(
    name: str,
    url: str,
    health: str,
    args: list[str],
    log: Path,
    *,
    env: dict[str, str] | None = None,
) -> UI:
    handle = log.open("wb")
    proc = subprocess.Popen(args, stdout=handle, stderr=subprocess.STDOUT, env=env)
    return UI(name, url, health, proc, log, handle)


def starting(ui: UI) -> str:
    """What to say while a started UI is not answering yet (MLflow's server took 80 s to
    listen on a loaded machine)."""
    return f"starting at {ui.url} (it can take a minute on a loaded machine) ..."


def wait_ready(uis: Sequence[UI], *, timeout: float = 120.0) -> None:
    """Wait until every started UI answers; ``TrackingError`` with its log if one exits."""
    deadline = time.monotonic() + timeout
    pending = [ui for ui in uis if ui.proc is not None]
    while pending:
        for ui in list(pending):
            assert ui.proc is not None
            if ui.proc.poll() is not None:
                raise TrackingError(ui.failure())
            if _answers(ui.health):
                pending.remove(ui)
        if pending and time.monotonic() > deadline:
            names = ", ".join(ui.name for ui in pending)
            raise TrackingError(f"{names} did not answer in {timeout:.0f} s (see {pending[0].log})")
        if pending:
            time.sleep(0.5)


def _answers(url: str) -> bool:
    try:
        with urllib.request.urlopen(url, timeout=2) as reply:
            return int(reply.status) < 500
    except urllib.error.HTTPError as exc:
        return exc.code < 500
    except (OSError, ValueError):
        return False


def _interrupt(_signum: int, _frame: object) -> None:
    raise KeyboardInterrupt


def interrupt_on_sigterm() -> None:
    """Make SIGTERM raise ``KeyboardInterrupt`` as Ctrl-C does, so that a caller's
    ``finally: stop(uis)`` runs and no server is left behind when the command is killed."""
    signal.signal(signal.SIGTERM, _interrupt)


def watch(uis: Sequence[UI]) -> UI:
    """Block until a started UI exits (returned) or this process is interrupted."""
    started = [ui for ui in uis if ui.proc is not None]
    while True:
        for ui in started:
            assert ui.proc is not None
            if ui.proc.poll() is not None:
                return ui
        time.sleep(1.0)


def stop(uis: Sequence[UI], *, timeout: float = 20.0) -> None:
    """Terminate the started UIs (then kill what is still there after ``timeout``)."""
    for ui in uis:
        if ui.proc is not None and ui.proc.poll() is None:
            ui.proc.terminate()
    for ui in uis:
        if ui.proc is None:
            continue
        try:
            ui.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            ui.proc.kill()
            ui.proc.wait()
        if ui.output is not None:
            ui.output.close()
