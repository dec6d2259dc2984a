"""Run ``cops-sweep`` in the test process, as its console script would, or as its own process;
and check what a command printed or left behind."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from cops.cli import main


def run_cli(*args: str) -> int:
    """``cops-sweep ARGS`` in-process; its exit code."""
    argv, environ = sys.argv, dict(os.environ)
    sys.argv = ["cops-sweep", *args]
    try:
        main()
    except SystemExit as exc:
        return int(exc.code or 0)
    finally:
        sys.argv = argv
        # What the command set in its environment (MLflow's progress-bar switch) ends with it,
        # as with a process of its own.
        os.environ.clear()
        os.environ.update(environ)
        # The command set up cops's logging for a terminal (its own handler, no propagation);
        # give later tests' caplog the records again, as in a fresh process.
        package = logging.getLogger("cops")
        package.handlers.clear()
        package.propagate = True
        package.setLevel(logging.NOTSET)
    return 0


def cli_output(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """``cops-sweep ARGS`` in-process: (exit code, stdout, stderr)."""
    code = run_cli(*args)
    out = capsys.readouterr()
    return code, out.out, out.err


def one_line_error(capsys: pytest.CaptureFixture[str], *needles: str) -> None:
    """Assert stderr is one ``error: ...`` line holding every needle."""
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    for needle in needles:
        assert needle in err[0], err[0]


def files_under(root: Path) -> set[Path]:
    """Every file and folder under ``root``, relative to it (what a command left behind)."""
    return {p.relative_to(root) for p in root.rglob("*")}


def _sigint_as_in_a_terminal() -> None:
    # Run from a background job without job control (`cmd &` in a script, as CI may be), the
    # tests inherit SIGINT ignored, and so would the command, where Python then installs no
    # KeyboardInterrupt handler. A terminal's Ctrl-C reaches a process that has one.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def cops_sweep(*args: str, cwd: Path, **popen: Any) -> subprocess.Popen[bytes]:
    """Start ``cops-sweep ARGS`` as its own process (stdout+stderr to a log under ``cwd``)."""
    cmd = [sys.executable, "-c", "from cops.cli import main; main()", *args]
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "OMP_NUM_THREADS": "1"}
    for var in ("COPS_STORAGE", "MLFLOW_TRACKING_URI", "COPS_RUNS_DIR"):
        env.pop(var, None)
    popen.setdefault("preexec_fn", _sigint_as_in_a_terminal)
    return subprocess.Popen(cmd, cwd=cwd, env=env, **popen)
