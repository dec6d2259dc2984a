"""The deployment files, checked for the fields they must have, since none can run here (no
Docker engine, no cluster): docker-compose.yml's wiring (ports and URLs agree, only the UIs
published and on loopback, no secret, commands the CLI accepts), the Kubernetes Jobs and the
SLURM array script. ``docker-compose config`` validates the compose file when installed (CI
installs Debian's)."""

from __future__ import annotations

import configparser
import os
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import pytest
import yaml
from typer.testing import CliRunner

from cops.cli import app

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = ROOT / "docker-compose.yml"
ENV_EXAMPLE = ROOT / ".env.example"
K8S = ROOT / "services" / "k8s"
SLURM = ROOT / "services" / "slurm" / "cops-worker.sbatch"

_VAR = re.compile(r"\$\{(\w+)(?::?[-?]([^}]*))?\}")
_URL = re.compile(r"\b(?:postgresql\+psycopg|https?)://[^\s'\",]+")


def _compose() -> dict[str, Any]:
    return yaml.safe_load(COMPOSE.read_text())


def _defaults(value: str) -> str:
    """``${VAR:-default}`` -> ``default`` (the value without an .env)."""
    return _VAR.sub(lambda m: m.group(2) or "", value)


def _env_example() -> dict[str, str]:
    out = {}
    for line in ENV_EXAMPLE.read_text().splitlines():
        if line.strip() and not line.lstrip().startswith("#"):
            key, _, value = line.partition("=")
            out[key.strip()] = value.strip()
    return out


def _as_env(env: Any) -> dict[str, str]:
    if isinstance(env, dict):
        return {k: str(v) for k, v in env.items()}
    return dict(item.split("=", 1) for item in env)


def _service_port(service: dict[str, Any]) -> int:
    """The port a service's own command listens on (``--port N``)."""
    command = [str(c) for c in service["command"]]
    return int(command[command.index("--port") + 1])


def _check_cli(command: list[str]) -> None:
    """``cops-sweep SUBCOMMAND`` exists and accepts every ``--option`` the file passes, and
    reads the URLs from the environment variables the deployment sets."""
    import typer.main

    assert command[0] == "cops-sweep", command
    result = CliRunner().invoke(app, [command[1], "--help"])
    assert result.exit_code == 0, result.output
    click_command = typer.main.get_command(app).commands[command[1]]  # type: ignore[attr-defined]
    options = {opt for p in click_command.params for opt in (*p.opts, *p.secondary_opts)}
    for arg in command[2:]:
        if arg.startswith("--"):
            assert arg in options, f"cops-sweep {command[1]} has no option {arg}"
        elif arg.endswith(".yaml"):
            assert (ROOT / arg).is_file(), f"{arg} does not exist"
    envvars = {p.envvar for p in click_command.params if p.envvar}
    assert {"COPS_STORAGE", "MLFLOW_TRACKING_URI", "COPS_RUNS_DIR"} <= envvars
    if command[1] == "worker":  # a worker joins by the study's name alone
        assert "--study" in command or "COPS_STUDY" in envvars


def test_compose_runs_the_five_services() -> None:
    services = _compose()["services"]
    assert set(services) == {"postgres", "mlflow", "optuna-dashboard", "coordinator", "worker"}
    for name in ("mlflow", "optuna-dashboard"):
        context = services[name]["build"]
        assert (ROOT / context / "Dockerfile").is_file()
    for name in ("coordinator", "worker"):
        assert services[name]["image"] == "cops-worker"
    assert (ROOT / services["coordinator"]["build"]["dockerfile"]).is_file()


def test_compose_publishes_only_the_uis_on_loopback() -> None:
    services = _compose()["services"]
    published = {name for name, s in services.items() if s.get("ports")}
    assert published == {"mlflow", "optuna-dashboard"}
    for name in published:
        for mapping in services[name]["ports"]:
            host, host_port, container_port = _defaults(str(mapping)).rsplit(":", 2)
            assert host == "127.0.0.1", f"{name} publishes {mapping} beyond loopback"
            assert int(container_port) == _service_port(services[name])
            assert host_port.isdigit()
    assert _env_example()["COPS_UI_HOST"] == "127.0.0.1"


def test_compose_urls_name_a_service_and_its_port() -> None:
    compose = _compose()
    services = compose["services"]
    ports = {
        "postgres": 5432,
        "mlflow": _service_port(services["mlflow"]),
        "localhost": _service_port(services["mlflow"]),  # the mlflow healthcheck, in-container
    }
    urls = _URL.findall(COMPOSE.read_text()) + _URL.findall(
        (ROOT / "services" / "mlflow" / "basic_auth.ini").read_text()
    )
    assert len(urls) >= 5
    init = (ROOT / "services" / "postgres" / "init" / "10-cops.sh").read_text()
    for url in urls:
        parts = urlsplit(_defaults(url))
        assert parts.hostname in ports, url
        assert parts.port == ports[parts.hostname], f"{url}: port != the service's"
        assert parts.password is None, f"{url}: a password in a URL"
        if parts.scheme.startswith("postgresql"):
            database = parts.path.strip("/")
            assert f"CREATE DATABASE {database} OWNER {parts.username};" in init, url
    workers = _as_env(services["worker"]["environment"])
    assert workers["MLFLOW_TRACKING_URI"] == f"http://mlflow:{ports['mlflow']}"
    command = [_defaults(str(c)) for c in services["mlflow"]["command"]]
    allowed = command[command.index("--allowed-hosts") + 1].split(",")
    assert f"mlflow:{ports['mlflow']}" in allowed
    published = _defaults(str(services["mlflow"]["ports"][0])).split(":")[1]
    assert f"127.0.0.1:{published}" in allowed and f"localhost:{published}" in allowed


def test_compose_postgres_keeps_its_data_and_creates_both_databases() -> None:
    compose = _compose()
    pg = compose["services"]["postgres"]
    assert "ports" not in pg
    volumes = [str(v) for v in pg["volumes"]]
    named = {v.split(":", 1)[0] for v in volumes if not v.startswith(".")}
    assert named and named <= set(compose["volumes"])
    (init_mount,) = [v for v in volumes if "docker-entrypoint-initdb.d" in v]
    assert (ROOT / init_mount.split(":", 1)[0]).is_dir()
    script = ROOT / "services" / "postgres" / "init" / "10-cops.sh"
    assert os.access(script, os.X_OK)
    assert subprocess.run(["sh", "-n", str(script)], check=False).returncode == 0


def test_compose_mlflow_serves_artifacts_with_basic_auth() -> None:
    compose = _compose()
    mlflow = compose["services"]["mlflow"]
    command = [_defaults(str(c)) for c in mlflow["command"]]
    assert command[:2] == ["mlflow", "server"]
    for flag in ("--backend-store-uri", "--serve-artifacts", "--artifacts-destination"):
        assert flag in command
    assert command[command.index("--host") + 1] == "0.0.0.0"  # inside its container only
    assert command[command.index("--app-name") + 1] == "basic-auth"
    destination = command[command.index("--artifacts-destination") + 1]
    mounts = {str(v).split(":")[1]: str(v).split(":")[0] for v in mlflow["volumes"]}
    assert mounts[destination] in compose["volumes"]  # artifacts on a named volume
    env = _as_env(mlflow["environment"])
    ini = configparser.ConfigParser()
    ini.read(ROOT / "services" / "mlflow" / "basic_auth.ini")
    assert env["MLFLOW_AUTH_CONFIG_PATH"] in mounts
    assert ini["mlflow"]["database_uri"].startswith("postgresql+psycopg://cops@postgres")
    assert "admin_password" not in ini["mlflow"]
    dockerfile = (ROOT / "services" / "mlflow" / "Dockerfile").read_text()
    assert "mlflow[auth]" in dockerfile and "psycopg" in dockerfile


def test_compose_holds_no_secret() -> None:
    text = COMPOSE.read_text()
    example = _env_example()
    secrets = {k: v for k, v in example.items() if re.search("PASSWORD|SECRET", k)}
    assert len(secrets) >= 4
    for key, _value in secrets.items():
        assert f"${{{key}:?" in text, f"{key} is not required from .env"
    for name, service in _compose()["services"].items():
        for key, value in _as_env(service.get("environment") or {}).items():
            if re.search("PASSWORD|SECRET", key):
                assert _VAR.fullmatch(value), f"{name}.{key} holds a literal value"
    for used in {m.group(1) for m in _VAR.finditer(text)}:
        assert used in example, f"${used} is missing from .env.example"
    ignored = (ROOT / ".gitignore").read_text().splitlines()
    assert ".env" in ignored


def test_compose_commands_exist_in_the_cli() -> None:
    services = _compose()["services"]
    worker = [_defaults(str(c)) for c in services["worker"]["command"]]
    assert worker[:2] == ["cops-sweep", "worker"]
    _check_cli(worker)
    coordinator = [_defaults(str(c)) for c in services["coordinator"]["command"]]
    assert coordinator[:2] == ["cops-sweep", "run"]
    assert coordinator[coordinator.index("--workers") + 1] == "0"
    _check_cli(coordinator)
    assert services["coordinator"]["restart"] == "no"
    assert services["worker"]["depends_on"]["coordinator"] == {
        "condition": "service_completed_successfully"
    }


def test_compose_workers_reserve_a_gpu_and_mount_the_dataset() -> None:
    worker = _compose()["services"]["worker"]
    (device,) = worker["deploy"]["resources"]["reservations"]["devices"]
    assert "gpu" in device["capabilities"] and device["count"] == 1
    assert "replicas" not in worker["deploy"]  # scaled with --scale worker=N
    mounts = [_defaults(str(v)) for v in worker["volumes"]]
    assert "./data:/app/data" in mounts  # data.root (data/MS2) is relative to /app
    assert _as_env(worker["environment"])["COPS_RUNS_DIR"] in {m.split(":")[1] for m in mounts}


def test_docker_compose_config_validates_the_file() -> None:
    binary = shutil.which("docker-compose")
    if binary is None:
        if os.environ.get("COPS_REQUIRE_SERVICES") == "1":
            pytest.fail("docker-compose is not installed (.ci/run installs it)", pytrace=False)
        pytest.skip("docker-compose is not installed")
    result = subprocess.run(
        [binary, "--env-file", str(ENV_EXAMPLE), "-f", str(COMPOSE), "config", "-q"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 0, result.stderr


def _k8s_container(name: str) -> tuple[dict[str, Any], dict[str, Any]]:
    (job,) = list(yaml.safe_load_all((K8S / name).read_text()))
    assert job["apiVersion"] == "batch/v1" and job["kind"] == "Job"
    pod = job["spec"]["template"]["spec"]
    assert pod["restartPolicy"] == "OnFailure"
    (container,) = pod["containers"]
    return job, container


def _k8s_env(container: dict[str, Any]) -> dict[str, Any]:
    return {e["name"]: e.get("value", e.get("valueFrom")) for e in container["env"]}


def test_k8s_worker_job_runs_parallel_workers_on_the_shared_services() -> None:
    job, container = _k8s_container("worker-job.yaml")
    assert job["spec"]["parallelism"] >= 2 and "completions" not in job["spec"]
    assert container["command"][:2] == ["cops-sweep", "worker"]
    _check_cli(container["command"])
    env = _k8s_env(container)
    storage = urlsplit(env["COPS_STORAGE"])
    assert storage.scheme == "postgresql+psycopg" and storage.password is None
    assert urlsplit(env["MLFLOW_TRACKING_URI"]).scheme == "http"
    for secret in ("PGPASSWORD", "MLFLOW_TRACKING_PASSWORD"):
        assert env[secret]["secretKeyRef"]["key"] in _env_example()
    assert container["resources"]["limits"]["nvidia.com/gpu"] == 1
    mounts = {m["mountPath"] for m in container["volumeMounts"]}
    assert {"/app/data", env["COPS_RUNS_DIR"]} <= mounts

    _, coordinator = _k8s_container("coordinator-job.yaml")
    command = coordinator["command"]
    assert command[:2] == ["cops-sweep", "run"] and command[command.index("--workers") + 1] == "0"
    _check_cli(command)
    assert _k8s_env(coordinator) == env


def test_slurm_array_runs_workers_on_the_shared_services() -> None:
    text = SLURM.read_text()
    directives = dict(
        line.removeprefix("#SBATCH ").split("=", 1)
        for line in text.splitlines()
        if line.startswith("#SBATCH ")
    )
    assert re.fullmatch(r"\d+-\d+(%\d+)?", directives["--array"])
    assert directives["--gres"].startswith("gpu:")
    assert directives["--signal"].startswith("TERM@")  # the worker re-queues its trial
    assert re.search(r'^srun cops-sweep worker --study "\$STUDY"$', text, re.M)
    _check_cli(["cops-sweep", "worker", "--study", "ablation_contr@paper"])
    storage = re.search(r'COPS_STORAGE="\$\{COPS_STORAGE:-([^}]+)\}"', text)
    assert storage and urlsplit(storage.group(1)).scheme == "postgresql+psycopg"
    assert urlsplit(storage.group(1)).password is None
    assert "MLFLOW_TRACKING_URI" in text and "COPS_RUNS_DIR" in text
    assert subprocess.run(["bash", "-n", str(SLURM)], check=False).returncode == 0
