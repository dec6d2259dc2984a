"""The browser tests' stores and servers (``tests/ui``): their records and the helpers that
copy a live SQLite store and start a server on a loopback port."""

from __future__ import annotations

import os
import sqlite3
import subprocess
import time
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path

import requests

from tests.helpers.trained import TrainedTrial


@dataclass(frozen=True)
class Stores:
    """The copied stores and the two studies in them."""

    root: Path
    tracking_uri: str
    storage_url: str
    grid: str  # the published 3-cell grid's study name
    trained: TrainedTrial  # the trial whose run has real per-epoch metrics (its ids still hold)


def copy_sqlite(src: Path, dst: Path) -> None:
    """A consistent copy of a live SQLite file (WAL mode: its last commits are in ``-wal``)."""
    with closing(sqlite3.connect(src)) as a, closing(sqlite3.connect(dst)) as b:
        a.backup(b)


def start(args: list[str], log: Path) -> subprocess.Popen[bytes]:
    """Start a server process with its output in ``log``, without the developer's own
    ``COPS_MLFLOW_UI_URL`` (the tests give the UIs' addresses themselves)."""
    env = {k: v for k, v in os.environ.items() if k != "COPS_MLFLOW_UI_URL"}
    with log.open("wb") as out:
        return subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT, env=env)


def wait_healthy(
    proc: subprocess.Popen[bytes], health: str, log: Path, timeout: float = 90.0
) -> None:
    """Wait until ``health`` answers (below 500); fail if the process exits or time runs out."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"{proc.args!r} exited with {proc.returncode}: {log.read_text()}")
        try:
            if requests.get(health, timeout=2).status_code < 500:
                return
        except requests.RequestException:
            pass
        time.sleep(0.5)
    raise AssertionError(f"{proc.args!r} did not answer {health} in {timeout:.0f} s")


@dataclass(frozen=True)
class Servers:
    """Where the two UIs answer."""

    mlflow: str  # base URL of `mlflow ui`
    dashboard: str  # base URL of `optuna-dashboard`
