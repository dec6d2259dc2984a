"""The scaled-out topology, for real and without Docker: the machine's PostgreSQL, an
``mlflow server`` subprocess on a free loopback port with a PostgreSQL backend store, and
``cops-sweep worker`` processes (the fixtures wiring them up are in tests/services/conftest.py).

PostgreSQL comes from ``$COPS_TEST_POSTGRES_URL`` (default
``postgresql+psycopg://postgres@127.0.0.1:5432/test``). When it does not answer, the tests
marked ``services`` skip, unless ``COPS_REQUIRE_SERVICES=1`` (CI), where they fail.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

# As in tests/sweep: a silent trial is failed after GRACE (3) seconds.
from tests.helpers.specs import GRACE, HEARTBEAT

BIN = Path(sys.executable).parent
DEFAULT_POSTGRES_URL = "postgresql+psycopg://postgres@127.0.0.1:5432/test"
_BOOT_TIMEOUT_S = 180.0  # a fresh store's migrations plus imports, on a loaded 2-core machine

# MLflow's client retries a refused connection 7 times with a backoff factor of 2 (minutes);
# bounded here so that a broken server fails a test in seconds, while a restart (tens of
# seconds) is still outlived.
MLFLOW_CLIENT_ENV = {
    "MLFLOW_HTTP_REQUEST_MAX_RETRIES": "7",
    "MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR": "1",
    "MLFLOW_HTTP_REQUEST_BACKOFF_JITTER": "0.5",
    "MLFLOW_HTTP_REQUEST_TIMEOUT": "30",
}


def postgres_url() -> str:
    """The test server's admin URL: ``$COPS_TEST_POSTGRES_URL`` or the default."""
    return os.environ.get("COPS_TEST_POSTGRES_URL", DEFAULT_POSTGRES_URL)


def unavailable(why: str) -> None:
    """Skip (or, with ``COPS_REQUIRE_SERVICES=1``, fail) a test that needs a service."""
    if os.environ.get("COPS_REQUIRE_SERVICES") == "1":
        pytest.fail(f"COPS_REQUIRE_SERVICES=1 but {why}", pytrace=False)
    pytest.skip(why)


@dataclass(frozen=True)
class Postgres:
    """The test server: an admin URL and helpers to make, cut and drop databases."""

    url: str  # SQLAlchemy URL of the admin database (COPS_TEST_POSTGRES_URL)

    def connect(self, database: str | None = None) -> Any:
        import psycopg
        from sqlalchemy.engine import make_url

        u = make_url(self.url)
        return psycopg.connect(
            host=u.host or "127.0.0.1",
            port=u.port or 5432,
            user=u.username,
            password=u.password,
            dbname=database or u.database,
            connect_timeout=5,
            autocommit=True,
        )

    def url_for(self, database: str, *, password: str | None = None) -> str:
        from sqlalchemy.engine import make_url

        u = make_url(self.url).set(drivername="postgresql+psycopg", database=database)
        if password is not None:
            u = u.set(password=password)
        return u.render_as_string(hide_password=False)

    def execute(self, sql: str, *params: Any) -> list[tuple[Any, ...]]:
        with self.connect() as conn:
            cur = conn.execute(sql, params or None)
            return list(cur.fetchall()) if cur.description else []

    def terminate(self, application_prefix: str, *, database: str, keep: str = "") -> int:
        """``pg_terminate_backend`` every session on ``database`` whose application_name has
        the prefix (but ``keep``, this process's own); how many were cut. Only the test's own
        database: another test process's sessions (``make test`` runs two) are not its to cut."""
        rows = self.execute(
            "SELECT pg_terminate_backend(pid) FROM pg_stat_activity "
            "WHERE datname = %s AND application_name LIKE %s AND application_name <> %s "
            "AND pid <> pg_backend_pid()",
            database,
            application_prefix + "%",
            keep,
        )
        return sum(1 for (ok,) in rows if ok)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class MlflowServer:
    """``mlflow server`` on a loopback port with a PostgreSQL backend store and served
    artifacts; ``stop``/``start`` restart it on the same port and store. ``app_name``
    (``basic-auth``) and ``env`` (its ``MLFLOW_AUTH_*``) run one of MLflow's server apps."""

    def __init__(
        self,
        backend_uri: str,
        artifacts: Path,
        log: Path,
        *,
        app_name: str | None = None,
        env: Mapping[str, str] | None = None,
    ) -> None:
        self.backend_uri, self.artifacts, self.log = backend_uri, artifacts, log
        self.app_name, self.env = app_name, dict(env or {})
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self._proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        cmd = [
            str(BIN / "mlflow"),
            "server",
            "--backend-store-uri",
            self.backend_uri,
            "--serve-artifacts",
            "--artifacts-destination",
            str(self.artifacts),
            "--host",
            "127.0.0.1",
            "--port",
            str(self.port),
            "--workers",
            "1",
            *(["--app-name", self.app_name] if self.app_name else []),
        ]
        with open(self.log, "ab") as out:
            # Its own process group: the server's uvicorn workers must die with it.
            self._proc = subprocess.Popen(
                cmd,
                stdout=out,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                # No job runner (MLflow's GenAI jobs; as cops-sweep ui starts MLflow).
                env={"MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false", **os.environ, **self.env},
            )
        self.wait_healthy()

    def healthy(self) -> bool:
        import requests

        try:
            return requests.get(self.url + "/health", timeout=2).ok
        except requests.RequestException:
            return False

    def wait_healthy(self) -> None:
        deadline = time.monotonic() + _BOOT_TIMEOUT_S
        while not self.healthy():
            assert self._proc is not None
            if self._proc.poll() is not None or time.monotonic() > deadline:
                tail = self.log.read_text(errors="replace")[-3000:]
                raise AssertionError(f"mlflow server did not come up:\n{tail}")
            time.sleep(0.5)

    def stop(self, *, kill: bool = False) -> None:
        """SIGTERM (``kill``: SIGKILL, a crash) to the server's process group."""
        if self._proc is None:
            return
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self._proc.pid, signal.SIGKILL if kill else signal.SIGTERM)
        try:
            self._proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self._proc.pid, signal.SIGKILL)
            self._proc.wait()
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self._proc.pid, signal.SIGKILL)  # stragglers of the group
        self._proc = None

    def api(self, method: str, endpoint: str, **kwargs: Any) -> Any:
        """One MLflow REST call (``/api/2.0/mlflow/<endpoint>``); its JSON."""
        import requests

        response = requests.request(
            method, f"{self.url}/api/2.0/mlflow/{endpoint}", timeout=30, **kwargs
        )
        response.raise_for_status()
        return response.json()

    def runs(self, experiment: str) -> list[dict[str, Any]]:
        """Every run of an experiment through the REST API (all pages)."""
        exp = self.api("GET", "experiments/get-by-name", params={"experiment_name": experiment})
        out: list[dict[str, Any]] = []
        token = None
        while True:
            body: dict[str, Any] = {
                "experiment_ids": [exp["experiment"]["experiment_id"]],
                "max_results": 500,
            }
            if token:
                body["page_token"] = token
            page = self.api("POST", "runs/search", json=body)
            out.extend(page.get("runs", []))
            token = page.get("next_page_token")
            if not token:
                return out


@dataclass
class Topology:
    """One test's view of the shared services: URLs, a scratch folder, process helpers."""

    root: Path
    storage_url: str
    mlflow: MlflowServer

    @property
    def tracking_uri(self) -> str:
        return self.mlflow.url

    def env(self, **extra: str) -> dict[str, str]:
        env = {k: v for k, v in os.environ.items() if not k.startswith(("COPS_", "MLFLOW_"))}
        env.update(
            PYTHONUNBUFFERED="1",
            OMP_NUM_THREADS="1",
            COPS_STORAGE=self.storage_url,
            MLFLOW_TRACKING_URI=self.tracking_uri,
            COPS_RUNS_DIR=str(self.root / "runs"),
            **MLFLOW_CLIENT_ENV,
        )
        env.update(extra)
        return env

    def cops_sweep(
        self, *args: str, log: str, env: Mapping[str, str] | None = None
    ) -> subprocess.Popen[bytes]:
        """``cops-sweep ARGS`` as a process, stdout+stderr to ``root/<log>``."""
        out = open(self.root / log, "ab")  # noqa: SIM115 - the child holds it; closed below
        try:
            return subprocess.Popen(
                [str(BIN / "cops-sweep"), *args],
                cwd=self.root,
                env=dict(env or self.env()),
                stdout=out,
                stderr=subprocess.STDOUT,
            )
        finally:
            out.close()

    def worker_args(self, spec: Path, *, seconds: float = 0.0) -> list[str]:
        return [
            "worker",
            str(spec),
            "--objective",
            "trivial",
            "--trial-seconds",
            str(seconds),
            "--heartbeat-interval",
            str(HEARTBEAT),
            "--grace-period",
            str(GRACE),
            "--poll-interval",
            "0.5",
        ]

    def sweep(self, spec: Path, **kwargs: Any) -> Any:
        from cops.sweep import Sweep

        return Sweep.load(
            spec,
            storage=self.storage_url,
            tracking_uri=self.tracking_uri,
            runs_dir=self.root / "runs",
            heartbeat_interval=HEARTBEAT,
            grace_period=GRACE,
            **kwargs,
        )


def wait_for(what: str, condition: Any, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.3)


def finish(procs: list[subprocess.Popen[bytes]], timeout: float = 180.0) -> list[int]:
    """Wait for every process (killing all of them past ``timeout``); their exit codes."""
    deadline = time.monotonic() + timeout
    codes = []
    try:
        for p in procs:
            codes.append(p.wait(timeout=max(0.1, deadline - time.monotonic())))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    return codes
