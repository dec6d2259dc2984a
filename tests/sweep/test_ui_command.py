"""``cops-sweep ui``: both UIs started, named and stopped together; bad input refused in one
line before anything starts. (The browser tests in ``tests/ui`` drive it with ``mlflow ui``.)"""

from __future__ import annotations

import shutil
import signal
import socket
import subprocess
from pathlib import Path

import optuna
import pytest
import requests

from cops import schema
from tests.helpers.cli import cops_sweep, files_under, one_line_error, run_cli
from tests.helpers.services import free_port, wait_for


def _storage(root: Path) -> str:
    url = f"sqlite:///{root / 'optuna.db'}"
    optuna.create_study(study_name="s", storage=url)
    return url


def test_it_serves_the_dashboard_names_the_tracking_server_and_stops_both(tmp_path: Path) -> None:
    port = free_port()
    args = ["ui", "--storage", _storage(tmp_path), "--tracking-uri", "http://127.0.0.1:9"]
    args += ["--runs-dir", str(tmp_path / "runs"), "--dashboard-port", str(port)]
    log = tmp_path / "ui.log"
    with log.open("wb") as out:
        proc = cops_sweep(*args, cwd=tmp_path, stdout=out, stderr=subprocess.STDOUT)
    try:

        def printed() -> bool:
            return "Ctrl-C stops them" in log.read_text() or proc.poll() is not None

        wait_for("cops-sweep ui's addresses", printed, timeout=90)
        text = log.read_text()
        assert proc.poll() is None, text
        # A tracking server is a UI already: named (in its training view), not started.
        view = schema.MLFLOW_UI_TRAINING_VIEW
        assert f"MLflow (tracking server): http://127.0.0.1:9/#/experiments?{view}" in text
        assert f"optuna-dashboard: http://127.0.0.1:{port}" in text
        studies = requests.get(f"http://127.0.0.1:{port}/api/studies", timeout=10).json()
        assert [s["study_name"] for s in studies["study_summaries"]] == ["s"]
    finally:
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=30)
    assert code == 0, log.read_text()
    assert log.read_text().splitlines()[-1] == "stopped optuna-dashboard"  # what it started
    with pytest.raises(requests.ConnectionError):  # the dashboard went with it
        requests.get(f"http://127.0.0.1:{port}/api/meta", timeout=2)


def test_a_server_that_cannot_start_is_one_line_with_its_log(tmp_path: Path) -> None:
    (tmp_path / "optuna.db").write_text("not a database")  # exists, so the dashboard starts
    args = ["ui", "--storage", f"sqlite:///{tmp_path / 'optuna.db'}"]
    args += ["--tracking-uri", "http://127.0.0.1:9", "--runs-dir", str(tmp_path / "runs")]
    args += ["--dashboard-port", str(free_port())]
    proc = cops_sweep(*args, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    _, err = proc.communicate(timeout=120)
    lines = err.decode().strip().splitlines()
    assert proc.returncode == 2
    assert len(lines) == 1 and lines[0].startswith("error: optuna-dashboard exited with"), lines
    assert str(tmp_path / "runs" / "logs" / "dash.log") in lines[0]  # where its whole log is
    assert "StorageInternalError" in lines[0]  # and the last lines of it


def test_a_port_in_use_is_refused_before_anything_starts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    storage = _storage(tmp_path)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        code = run_cli(
            "ui",
            "--storage",
            storage,
            "--tracking-uri",
            "http://127.0.0.1:9",
            "--runs-dir",
            str(tmp_path / "runs"),
            "--dashboard-port",
            str(port),
        )
    one_line_error(capsys, f"cannot listen on 127.0.0.1:{port}", "--dashboard-port")
    assert code == 2 and not (tmp_path / "runs").exists()


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (["--runs-dir", "{tmp}/none"], ["none/optuna.db does not exist", "--runs-dir"]),
        (["--storage", "mongodb://x"], ["storage: 'mongodb://x'", "expected sqlite:///PATH"]),
        (["--storage", "{storage}"], ["none/mlflow.db does not exist", "--tracking-uri"]),
        (["--storage", "{storage}", "--tracking-uri", "file:///x"], ["./mlruns file store"]),
        (["--storage", "{storage}", "--tracking-uri", "{junk}"], ["not a readable MLflow"]),
    ],
)
def test_bad_stores_are_refused_before_anything_starts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], needles: list[str]
) -> None:
    (tmp_path / "stores").mkdir()
    storage = _storage(tmp_path / "stores")
    (tmp_path / "stores" / "mlflow.db").write_text("not a database")
    junk = f"sqlite:///{tmp_path / 'stores' / 'mlflow.db'}"
    before = files_under(tmp_path)
    filled = [a.format(tmp=tmp_path, storage=storage, junk=junk) for a in args]
    code = run_cli("ui", "--runs-dir", str(tmp_path / "none"), *filled)
    one_line_error(capsys, *needles)
    assert code == 2
    assert files_under(tmp_path) == before  # no log folder, no store created


def test_it_names_mlflow_while_it_starts_and_gives_its_address_once_it_answers(
    tmp_path: Path, mlflow_template: Path
) -> None:
    shutil.copy(mlflow_template, tmp_path / "mlflow.db")
    m_port, d_port = free_port(), free_port()
    args = ["ui", "--storage", _storage(tmp_path), "--runs-dir", str(tmp_path / "runs")]
    args += ["--tracking-uri", f"sqlite:///{tmp_path / 'mlflow.db'}"]
    args += ["--mlflow-port", str(m_port), "--dashboard-port", str(d_port)]
    health = f"http://127.0.0.1:{m_port}/health"
    log = tmp_path / "ui.log"
    with log.open("wb") as out:
        proc = cops_sweep(*args, cwd=tmp_path, stdout=out, stderr=subprocess.STDOUT)
    try:
        url = f"http://127.0.0.1:{m_port}/#/experiments?{schema.MLFLOW_UI_TRAINING_VIEW}"
        starting = f"mlflow ui: starting at {url} (it can take a minute on a loaded machine)"
        wait_for(
            "the starting line", lambda: starting in log.read_text() or proc.poll() is not None
        )
        with pytest.raises(requests.ConnectionError):  # said while MLflow does not answer yet
            requests.get(health, timeout=2)
        wait_for("its address", lambda: "Ctrl-C stops them" in log.read_text(), timeout=150)
        lines = log.read_text().splitlines()
        assert requests.get(health, timeout=10).status_code == 200
        assert lines.index(f"mlflow ui: {url}") > next(
            i for i, ln in enumerate(lines) if ln.startswith(starting)
        )
        # Without MLflow's job runner (Huey consumers for GenAI jobs), which slows its start.
        assert not [c for c in _descendants(proc.pid) if "huey" in c], _descendants(proc.pid)
    finally:
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=40)
    assert code == 0, log.read_text()


def _descendants(pid: int) -> list[str]:
    """The command lines of every process under ``pid`` (Linux's /proc)."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue  # gone meanwhile
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    found, todo = [], list(children.get(pid, []))
    while todo:
        child = todo.pop()
        try:
            found.append((Path("/proc") / str(child) / "cmdline").read_text().replace("\0", " "))
        except OSError:
            continue
        todo += children.get(child, [])
    return found
