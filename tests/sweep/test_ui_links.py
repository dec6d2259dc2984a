"""The notes' links into MLflow's UI follow the address it is served at: ``cops-sweep ui``
points them at its own port (or ``--mlflow-ui-url`` / ``COPS_MLFLOW_UI_URL``) on start, once;
publishing keeps that base; a note edited by hand stays; a bad base is one line. (The
browser follows every link in ``tests/ui/test_notes.py``.)"""

from __future__ import annotations

import re
import shutil
import signal
import subprocess
from pathlib import Path

import optuna
import pytest
from optuna_dashboard import get_note, save_note

from cops.errors import ConfigError
from cops.sweep import Sweep, run_sweep, run_worker, trivial_objective
from cops.sweep._optuna import relink_notes
from cops.sweep.publish import publish_tables
from cops.sweep.ui import MLFLOW_UI_DEFAULT, MLFLOW_UI_URL_ENV
from tests.helpers.cli import cops_sweep, files_under, one_line_error, run_cli
from tests.helpers.services import free_port, wait_for
from tests.helpers.specs import cli_args, sweep_options, tiny_spec, write_spec

TABLE = {"caption": "tiny", "metrics": ["rmse"]}
LINK = re.compile(r"https?://\S+?(?=/#/experiments/)")


@pytest.fixture
def published(tmp_path: Path, mlflow_template: Path, monkeypatch: pytest.MonkeyPatch) -> Sweep:
    """A 3-cell grid run with the trivial objective and published, no base in the env."""
    monkeypatch.delenv(MLFLOW_UI_URL_ENV, raising=False)
    shutil.copy(mlflow_template, tmp_path / "mlflow.db")
    path = write_spec(tmp_path / "tiny.yaml", tiny_spec(cells=3, table=TABLE))
    sweep = Sweep.load(path, profile="synthetic", **sweep_options(tmp_path))
    run_sweep(sweep, workers=0)
    run_worker(sweep, objective=trivial_objective, poll_interval=0.2)
    publish_tables(sweep)
    return sweep


def _notes(storage: str, name: str) -> dict[str, str]:
    """The study's note and each trial's, by trial number ("study" for the study's)."""
    study = optuna.load_study(study_name=name, storage=storage)
    notes = {"study": get_note(study)}
    for t in study.get_trials():
        notes[str(t.number)] = get_note(optuna.Trial(study, t._trial_id))
    return notes


def _bases(notes: dict[str, str]) -> set[str]:
    return {m for text in notes.values() for m in LINK.findall(text)}


def test_cops_sweep_ui_points_every_note_at_the_mlflow_it_names(published: Sweep) -> None:
    root = Path(published.runs_dir).parent
    assert _bases(_notes(published.storage_url, published.name)) == {MLFLOW_UI_DEFAULT}
    base = "http://127.0.0.1:5911"  # as if behind a proxy: not the tracking server's address
    args = ["ui", "--storage", published.storage_url, "--tracking-uri", "http://127.0.0.1:9"]
    args += ["--runs-dir", str(root / "runs"), "--mlflow-ui-url", base + "/"]

    def serve(log: Path) -> str:
        port = free_port()
        with log.open("wb") as out:
            proc = cops_sweep(
                *args, "--dashboard-port", str(port), cwd=root, stdout=out, stderr=subprocess.STDOUT
            )
        try:
            wait_for(
                "its addresses", lambda: "Ctrl-C" in log.read_text() or proc.poll() is not None
            )
        finally:
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=30) == 0, log.read_text()
        return log.read_text()

    text = serve(root / "first.log")
    notes = _notes(published.storage_url, published.name)
    assert len(notes) == 4 and _bases(notes) == {base}  # the study's and 3 trials', all moved
    assert f"notes: their MLflow links now start with {base}\n" in text
    lines = text.splitlines()
    dashboard = [i for i, ln in enumerate(lines) if ln.startswith("optuna-dashboard: ")]
    notes_line = next(i for i, ln in enumerate(lines) if ln.startswith("notes: "))
    # Named while it starts, its notes pointed before its address is given.
    assert "starting at" in lines[dashboard[0]] and dashboard[0] < notes_line < dashboard[1]
    # Once is enough: a second start on the same base rewrites nothing.
    assert "notes:" not in serve(root / "second.log")
    assert _notes(published.storage_url, published.name) == notes


def test_a_note_edited_by_hand_stays_and_relinking_is_idempotent(published: Sweep) -> None:
    study = published.study()
    assert study is not None
    mine = optuna.Trial(study, study.get_trials()[1]._trial_id)
    save_note(mine, f"my reading: {MLFLOW_UI_DEFAULT}/#/experiments/9/runs/x")
    assert relink_notes(study, "http://127.0.0.1:5911") == 3  # the study's and two trials'
    assert get_note(mine) == f"my reading: {MLFLOW_UI_DEFAULT}/#/experiments/9/runs/x"
    assert relink_notes(study, "http://127.0.0.1:5911") == 0
    publish_tables(published)  # publishing again keeps the base the notes have
    notes = _notes(published.storage_url, published.name)
    del notes["1"]
    assert _bases(notes) == {"http://127.0.0.1:5911"}


def test_publishing_uses_cops_mlflow_ui_url(
    published: Sweep, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(MLFLOW_UI_URL_ENV, "https://lab.example/mlflow/")
    publish_tables(published)
    assert _bases(_notes(published.storage_url, published.name)) == {"https://lab.example/mlflow"}
    monkeypatch.setenv(MLFLOW_UI_URL_ENV, "lab.example:5000")
    with pytest.raises(ConfigError, match=f"{MLFLOW_UI_URL_ENV}: 'lab.example:5000': expected"):
        publish_tables(published)


@pytest.mark.parametrize(
    ("url", "needle"),
    [
        ("ftp://lab.example", "expected http(s)://HOST[:PORT][/PATH]"),
        ("http://lab.example:99999", "expected http(s)://HOST[:PORT][/PATH]"),
        ("http://lab.example/#/x", "expected http(s)://HOST[:PORT][/PATH]"),
        ("http://me:secret@lab.example", "'http://me:***@lab.example': a password would be"),
    ],
)
def test_a_bad_mlflow_ui_url_is_one_line_before_anything_starts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], url: str, needle: str
) -> None:
    storage = f"sqlite:///{tmp_path / 'optuna.db'}"
    optuna.create_study(study_name="s", storage=storage)
    before = files_under(tmp_path)
    code = run_cli(
        "ui",
        "--storage",
        storage,
        "--tracking-uri",
        "http://127.0.0.1:9",
        "--runs-dir",
        str(tmp_path / "runs"),
        "--mlflow-ui-url",
        url,
    )
    one_line_error(capsys, needle, "--mlflow-ui-url or COPS_MLFLOW_UI_URL")
    assert code == 2 and files_under(tmp_path) == before  # no server, no log folder


def test_run_refuses_a_bad_cops_mlflow_ui_url_before_any_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Publishing writes the links after the last trial: a bad base must stop ``run`` at its
    start, not after hours of training."""
    monkeypatch.setenv(MLFLOW_UI_URL_ENV, "lab.example:5000")
    path = write_spec(tmp_path / "tiny.yaml", tiny_spec(cells=2))
    before = files_under(tmp_path)
    code = run_cli("run", str(path), "--profile", "synthetic", *cli_args(tmp_path / "stores"))
    one_line_error(capsys, f"{MLFLOW_UI_URL_ENV}: 'lab.example:5000': expected")
    assert code == 2 and files_under(tmp_path) == before  # no store, no data, no run
