"""Runtime events are log lines: timestamped, at a level the user picks, and every one shown.

``warnings.warn`` shows a message once per call site, so a long-lived worker printed its first
``claim: OperationalError; retrying`` and hid every later one. These tests hold the logging
that replaced it: a retried ``OperationalError`` is logged every time, with a timestamp, and a
worker started by the coordinator writes such lines into its log file.
"""

from __future__ import annotations

import logging
import re
import subprocess
import sys
from pathlib import Path

import pytest
from sqlalchemy.exc import OperationalError

from cops.sweep.storage import retry_transient
from tests.helpers.cli import cli_output
from tests.helpers.specs import cli_args, tiny_spec, write_spec

TIMESTAMP = r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3}"


def _flaky(failures: int) -> object:
    """A call that raises a lost-connection OperationalError ``failures`` times, then works."""
    left = [failures]

    def call() -> str:
        if left[0]:
            left[0] -= 1
            raise OperationalError("SELECT 1", {}, Exception("server closed the connection"))
        return "ok"

    return call


def test_every_retry_is_logged_not_only_the_first(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="cops")
    for _ in range(3):  # the same call site three times, as a worker's claim loop does
        assert retry_transient(_flaky(2), what="claim", delay=0.0) == "ok"  # type: ignore[arg-type]
    retries = [r for r in caplog.records if r.name == "cops.sweep.storage"]
    assert len(retries) == 6
    assert all(r.levelno == logging.WARNING for r in retries)
    assert [r.getMessage().split(":")[0] for r in retries] == ["claim"] * 6
    assert "OperationalError; retrying (1/7)" in retries[0].getMessage()
    assert "OperationalError; retrying (2/7)" in retries[1].getMessage()


def test_cli_logging_is_timestamped_and_honours_the_level(tmp_path: Path) -> None:
    code = (
        "from cops.cli._common import setup_logging\n"
        "from tests.sweep.test_logging import _flaky\n"
        "from cops.sweep.storage import retry_transient\n"
        "import sys\n"
        "setup_logging(sys.argv[1])\n"
        "for _ in range(2):\n"
        "    retry_transient(_flaky(1), what='claim', delay=0.0)\n"
    )
    root = Path(__file__).resolve().parents[2]

    def stderr(level: str) -> list[str]:
        run = subprocess.run(
            [sys.executable, "-c", code, level], capture_output=True, text=True, cwd=root
        )
        assert run.returncode == 0, run.stderr
        return run.stderr.splitlines()

    lines = stderr("info")
    pattern = rf"^{TIMESTAMP} WARNING cops\.sweep\.storage: claim: OperationalError; retrying"
    assert len(lines) == 2 and all(re.match(pattern, line) for line in lines), lines
    assert stderr("error") == []  # a warning is below the error level


def test_bad_log_level_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = cli_output(["--log-level", "loud", "studies"], capsys)
    assert code == 2
    assert (
        err
        == "error: --log-level: expected one of ['debug', 'info', 'warning', 'error'], got 'loud'\n"
    )


def test_a_coordinated_worker_logs_with_timestamps(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = write_spec(tmp_path / "tiny.yaml", tiny_spec(cells=2))
    args = ["run", str(path), "--profile", "synthetic", *cli_args(tmp_path)]
    code, _, _ = cli_output([*args, "--workers", "1", "--objective", "trivial"], capsys)
    assert code == 0
    log = (tmp_path / "runs" / "logs" / "tiny@synthetic" / "worker-0.log").read_text()
    done = [line for line in log.splitlines() if "COMPLETE in" in line]
    assert len(done) == 2, log
    pattern = rf"^{TIMESTAMP} INFO cops\.sweep\.worker: trial \d+ '[^']+' seed 0: COMPLETE in"
    assert all(re.match(pattern, line) for line in done), done


def test_optuna_is_quieted_once_it_is_imported_and_not_imported_for_it() -> None:
    """The commands keep Optuna's INFO lines out (``cops.cli._quiet``) without importing it:
    a command refused before any work does not pay for Optuna and numpy."""
    code = (
        "import sys\n"
        "from cops.cli._quiet import quiet_libraries\n"
        "quiet_libraries(); quiet_libraries()\n"
        "import importlib.util; assert importlib.util.find_spec('optuna')  # asks, imports not\n"
        "print('optuna' in sys.modules)\n"
        "import optuna\n"
        "optuna.create_study()\n"
        "print(optuna.logging.get_verbosity(), type(optuna.__spec__.loader).__name__)\n"
        "print(sum(type(f).__name__ == '_AfterImport' for f in sys.meta_path))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", str(logging.WARNING), "SourceFileLoader", "0"]
    assert "A new study created" not in out.stderr, out.stderr
