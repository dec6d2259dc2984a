"""MLflow's basic auth, held by a test: ``mlflow server --app-name basic-auth`` on loopback
answers 401 without credentials and 200 with them; workers authenticate from
``MLFLOW_TRACKING_USERNAME`` / ``MLFLOW_TRACKING_PASSWORD``; a wrong password stops a worker
with one clear line before it claims anything."""

from __future__ import annotations

import secrets
from collections.abc import Iterator

import pytest
import requests

from cops.sweep import run_sweep
from cops.sweep.slurm import SlurmSettings, submit_workers
from tests.helpers.services import MlflowServer, Postgres, Topology, finish
from tests.helpers.slurm import SlurmCluster
from tests.helpers.specs import tiny_spec, write_spec

pytestmark = pytest.mark.services

ADMIN = "admin"


@pytest.fixture(scope="module")
def password() -> str:
    return secrets.token_urlsafe(12)


@pytest.fixture(scope="module")
def auth_server(
    tmp_path_factory: pytest.TempPathFactory, postgres: Postgres, password: str
) -> Iterator[MlflowServer]:
    root = tmp_path_factory.mktemp("mlflow-auth")
    name = f"cops_test_{secrets.token_hex(4)}_mlflow_auth"
    postgres.execute(f'CREATE DATABASE "{name}"')
    ini = root / "basic_auth.ini"
    ini.write_text(
        "[mlflow]\n"
        "default_permission = READ\n"
        f"database_uri = sqlite:///{root / 'users.db'}\n"
        f"admin_username = {ADMIN}\n"
        "authorization_function = mlflow.server.auth:authenticate_request_basic_auth\n"
    )
    server = MlflowServer(
        postgres.url_for(name),
        root / "artifacts",
        root / "server.log",
        app_name="basic-auth",
        env={
            "MLFLOW_AUTH_CONFIG_PATH": str(ini),
            "MLFLOW_AUTH_ADMIN_PASSWORD": password,
            "MLFLOW_FLASK_SERVER_SECRET_KEY": secrets.token_hex(16),  # its CSRF protection
        },
    )
    server.start()
    try:
        yield server
    finally:
        server.stop(kill=True)
        postgres.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def test_basic_auth_is_enforced_and_workers_authenticate_from_the_environment(
    monkeypatch: pytest.MonkeyPatch,
    topology: Topology,
    auth_server: MlflowServer,
    password: str,
) -> None:
    search = f"{auth_server.url}/api/2.0/mlflow/experiments/search?max_results=1"
    assert requests.get(search, timeout=30).status_code == 401
    assert requests.get(search, timeout=30, auth=(ADMIN, "wrong")).status_code == 401
    assert requests.get(search, timeout=30, auth=(ADMIN, password)).status_code == 200

    topology = Topology(topology.root, topology.storage_url, auth_server)
    monkeypatch.setenv("MLFLOW_TRACKING_USERNAME", ADMIN)
    monkeypatch.setenv("MLFLOW_TRACKING_PASSWORD", password)
    path = write_spec(topology.root / "auth.yaml", tiny_spec("auth", cells=2))
    sweep = topology.sweep(path, profile="synthetic")
    assert run_sweep(sweep, workers=0).enqueued.added == 2
    args = [*topology.worker_args(path), "--profile", "synthetic"]

    # A wrong password: one line naming what to fix, a usage exit, and no trial claimed.
    creds = {"MLFLOW_TRACKING_USERNAME": ADMIN, "MLFLOW_TRACKING_PASSWORD": "wrong"}
    wrong = topology.cops_sweep(*args, log="wrong.log", env=topology.env(**creds))
    assert finish([wrong], timeout=180) == [2]
    out = (topology.root / "wrong.log").read_text()
    (line,) = [x for x in out.splitlines() if " INFO " not in x]  # beside the startup log
    assert line.startswith("error: ") and "Traceback" not in out, out[-3000:]
    assert "MLFLOW_TRACKING_PASSWORD" in line and "401" in line, line
    assert password not in out
    assert sweep.status()["WAITING"] == 2 and sweep.status()["RUNNING"] == 0

    creds["MLFLOW_TRACKING_PASSWORD"] = password
    right = topology.cops_sweep(*args, log="right.log", env=topology.env(**creds))
    assert finish([right], timeout=180) == [0], (topology.root / "right.log").read_text()[-3000:]
    assert sweep.status()["COMPLETE"] == 2
    # The runs, read with the credentials (MlflowServer.runs sends none).
    exp = requests.get(
        f"{auth_server.url}/api/2.0/mlflow/experiments/get-by-name",
        params={"experiment_name": sweep.name},
        auth=(ADMIN, password),
        timeout=30,
    ).json()["experiment"]
    found = requests.post(
        f"{auth_server.url}/api/2.0/mlflow/runs/search",
        json={"experiment_ids": [exp["experiment_id"]], "max_results": 50},
        auth=(ADMIN, password),
        timeout=30,
    ).json()["runs"]
    trial_runs = [
        r
        for r in found
        if {t["key"]: t["value"] for t in r["data"]["tags"]}.get("cops.role") == "trial"
    ]
    assert sorted(r["info"]["status"] for r in trial_runs) == ["FINISHED", "FINISHED"]


def test_a_slurm_task_with_a_wrong_password_says_so_in_one_line_and_claims_nothing(
    monkeypatch: pytest.MonkeyPatch,
    topology: Topology,
    auth_server: MlflowServer,
    password: str,
    slurm_cluster: SlurmCluster,
) -> None:
    """An array task whose environment has a wrong MLflow password: one ``error:`` line in
    its log (no traceback, no password), the task FAILED, both trials still WAITING."""
    topology = Topology(topology.root, topology.storage_url, auth_server)
    monkeypatch.setenv("MLFLOW_TRACKING_USERNAME", ADMIN)
    monkeypatch.setenv("MLFLOW_TRACKING_PASSWORD", password)
    path = write_spec(topology.root / "auth.yaml", tiny_spec("auth_slurm", cells=2))
    sweep = topology.sweep(path, profile="synthetic")
    assert run_sweep(sweep, workers=0, objective="trivial").enqueued.added == 2

    # The tasks inherit this environment (sbatch passes it on), with the wrong password.
    monkeypatch.setenv("MLFLOW_TRACKING_PASSWORD", "wrong")
    for key in ("SLURM_CONF", "PATH"):
        monkeypatch.setenv(key, slurm_cluster.env[key])
    settings = SlurmSettings(cpus_per_task=1, mem="1G", time="5")
    array = submit_workers(sweep, count=1, settings=settings)
    slurm_cluster.wait_for_state(array.job_id, {"FAILED"}, timeout=120)
    (log,) = array.folder.rglob("*_log.err")
    text = log.read_text()
    lines = [x for x in text.splitlines() if "error:" in x and "cops." in x]
    assert len(lines) == 1 and "Traceback" not in text, text[-3000:]
    assert "401" in lines[0] and "MLFLOW_TRACKING_PASSWORD" in lines[0], lines
    assert password not in text and "wrong" not in text
    assert sweep.status()["WAITING"] == 2 and sweep.status()["RUNNING"] == 0
