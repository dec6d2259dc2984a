"""Shared CLI plumbing: one-line errors with exit code 2, the flag a field came from, logging."""

from __future__ import annotations

import logging
import os
import sys
from typing import TYPE_CHECKING, NoReturn

import typer

from cops.errors import CopsError, PreflightError

if TYPE_CHECKING:
    from cops.sweep import Sweep

__all__ = ["LOG_LEVELS", "UsageError", "fail", "render_error", "run", "setup_logging"]


class UsageError(Exception):
    """Bad input from the user that no library call saw (a flag's format): exit code 2."""


#: Library error fields that are set by a command-line flag of the same meaning. The library
#: names fields (``source``); the CLI tells the user which flag to fix (``--source``). Store
#: URLs keep their setting's name (``storage``), as they may come from the environment too.
FIELD_FLAGS: dict[str, str] = {
    "source": "--source",
    "compare_paper": "--compare-paper",
    "format": "--format",
    "objective": "--objective",
    "set": "--set",
    "data_root": "--data-root",
    "model": "MODEL",
    "modality": "--modality",
    "gt": "--gt",
    "split": "--split",
    "input": "--input",
    "out": "--out",
    "study": "--study",
}

LOG_LEVELS = ("debug", "info", "warning", "error")
_LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def fail(message: str, code: int = 2) -> NoReturn:
    """Print ``error: message`` on stderr as one line and exit with ``code``."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def explain_missing_study(sweep: Sweep) -> None:
    """For a sweep with no study yet (``status``, ``table``, ``plot``): a study of the same
    spec and profile with other ``--set``/``--data-root`` is an error naming them
    (``Sweep.check_overrides``); one of another profile is a ``note:`` line on stderr
    (``cops-sweep table ablation_contr`` after ``make demo``, which ran ``--profile
    synthetic``), so an empty result is not taken for a lost one."""
    sweep.check_overrides()
    others = sweep.other_profiles()
    if not others:
        return
    # deferred: --help must not import cops._util (test_layers).
    from cops._util import mask_url

    which = f"profile {others[0]}" if len(others) == 1 else f"profiles {', '.join(others)}"
    typer.echo(
        f"note: no study {sweep.name} in {mask_url(sweep.storage_url)} yet; it holds "
        f"{sweep.spec.name} with {which}: add --profile {others[0]}",
        err=True,
    )


def render_error(exc: CopsError) -> str:
    """The one line the CLI prints for ``exc``: a field set by a flag is named as the flag."""
    if exc.field in FIELD_FLAGS:
        where = f"{exc.source}: " if exc.source else ""
        return f"{where}{FIELD_FLAGS[exc.field]}: {exc.detail}"
    return exc.message


def setup_logging(level: str | None = None) -> None:
    """Timestamped log lines on stderr at ``level`` (default ``$COPS_LOG_LEVEL`` or ``info``).

    The level is put in ``COPS_LOG_LEVEL`` so that the workers a command starts log alike.
    Only ``cops``'s loggers are configured; the sweep commands quiet Optuna's and MLflow's
    INFO lines themselves.
    """
    name = (level or os.environ.get("COPS_LOG_LEVEL") or "info").lower()
    if name not in LOG_LEVELS:
        fail(f"--log-level: expected one of {list(LOG_LEVELS)}, got {name!r}")
    os.environ["COPS_LOG_LEVEL"] = name
    handler = _StderrHandler()
    handler.setFormatter(logging.Formatter(_LOG_FORMAT))
    package = logging.getLogger("cops")
    package.handlers[:] = [h for h in package.handlers if not isinstance(h, _StderrHandler)]
    package.addHandler(handler)
    package.setLevel(name.upper())
    # Ours alone prints cops's records: a library that configures the root logger (some call
    # logging.basicConfig on import) would print each line a second time.
    package.propagate = False


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is when a record comes (a test may have swapped it)."""

    def emit(self, record: logging.LogRecord) -> None:
        self.stream = sys.stderr
        super().emit(record)


def run(app: typer.Typer) -> None:
    """Run ``app``; bad input (any ``CopsError``, or a ``UsageError``) becomes
    ``error: <one line>`` on stderr and exit code 2.

    MLflow draws a progress bar for every artifact download (a checkpoint, a registered
    model); where stderr is not a terminal (a pipe, a worker's log file) that is a line of
    carriage-return noise per file, so it is off there unless the user set
    ``MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR`` themselves."""
    if not sys.stderr.isatty():
        os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    try:
        app()  # standalone: click prints its own usage errors and exits 2
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        sys.exit(130)
    except PreflightError as exc:
        for problem in exc.problems:  # one line per problem, each with its fix
            typer.echo(
                f"error: {exc.source}: {problem}" if exc.source else f"error: {problem}", err=True
            )
        sys.exit(2)
    except CopsError as exc:
        typer.echo(f"error: {render_error(exc)}", err=True)
        for line in exc.more:  # every error of a spec, one per line
            typer.echo(f"error: {line}", err=True)
        sys.exit(2)
    except UsageError as exc:
        typer.echo(f"error: {exc}", err=True)
        sys.exit(2)
