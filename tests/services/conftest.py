"""Fixtures for the scaled-out topology: the machine's PostgreSQL (a fresh database per
session), an ``mlflow server`` subprocess with a PostgreSQL backend store, and one test's
``Topology`` over them, and a real single-node SLURM cluster. The helpers they build on are in
``tests.helpers.services`` and ``tests.helpers.slurm``.
"""

from __future__ import annotations

import secrets
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.helpers.services import (
    MLFLOW_CLIENT_ENV,
    MlflowServer,
    Postgres,
    Topology,
    postgres_url,
    unavailable,
)
from tests.helpers.slurm import SlurmCluster, SlurmError, slurm_available


@pytest.fixture(scope="session")
def postgres() -> Postgres:
    pg = Postgres(postgres_url())
    try:
        pg.execute("SELECT 1")
    except Exception as exc:
        unavailable(f"PostgreSQL at {pg.url} is unreachable ({type(exc).__name__})")
    return pg


@pytest.fixture(scope="session")
def databases(postgres: Postgres) -> Iterator[dict[str, str]]:
    """Fresh ``optuna`` and ``mlflow`` databases for this session, dropped afterwards."""
    tag = secrets.token_hex(4)
    names = {"optuna": f"cops_test_{tag}_optuna", "mlflow": f"cops_test_{tag}_mlflow"}
    for name in names.values():
        postgres.execute(f'CREATE DATABASE "{name}"')
    try:
        yield names
    finally:
        for name in names.values():
            postgres.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.fixture(scope="session")
def mlflow_server(
    tmp_path_factory: pytest.TempPathFactory, postgres: Postgres, databases: dict[str, str]
) -> Iterator[MlflowServer]:
    root = tmp_path_factory.mktemp("mlflow-server")
    server = MlflowServer(
        postgres.url_for(databases["mlflow"]), root / "artifacts", root / "server.log"
    )
    server.start()
    try:
        yield server
    finally:
        server.stop(kill=True)


@pytest.fixture
def topology(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    postgres: Postgres,
    databases: dict[str, str],
    mlflow_server: MlflowServer,
) -> Topology:
    monkeypatch.chdir(tmp_path)
    for key, value in MLFLOW_CLIENT_ENV.items():
        monkeypatch.setenv(key, value)
    for var in ("COPS_STORAGE", "MLFLOW_TRACKING_URI", "COPS_RUNS_DIR"):
        monkeypatch.delenv(var, raising=False)
    return Topology(tmp_path, postgres.url_for(databases["optuna"]), mlflow_server)


@pytest.fixture(scope="session")
def slurm_cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SlurmCluster]:
    """A real single-node SLURM cluster (services/slurm/single-node.sh) on free loopback
    ports, for the session; SLURM commands need its ``env`` (SLURM_CONF), which is set
    nowhere else. Skips (fails under COPS_REQUIRE_SERVICES=1) without root or slurm-wlm."""
    why = slurm_available()
    if why is not None:
        unavailable(why)
    cluster = SlurmCluster(tmp_path_factory.mktemp("slurm"))
    try:
        cluster.start()  # on failure the script has stopped what it started
    except SlurmError as exc:
        unavailable(f"single-node.sh start failed: {exc}")
    try:
        yield cluster
    finally:
        cluster.stop()
