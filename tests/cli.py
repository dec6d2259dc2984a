"""Run ``cops-sweep`` in the test process, as its console script would."""

from __future__ import annotations

import sys

import pytest

from cops.cli import main


def run_cli(*args: str) -> int:
    """``cops-sweep ARGS`` in-process; its exit code."""
    argv = sys.argv
    sys.argv = ["cops-sweep", *args]
    try:
        main()
    except SystemExit as exc:
        return int(exc.code or 0)
    finally:
        sys.argv = argv
    return 0


def cli_output(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """``cops-sweep ARGS`` in-process: (exit code, stdout, stderr)."""
    code = run_cli(*args)
    out = capsys.readouterr()
    return code, out.out, out.err
