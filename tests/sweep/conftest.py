"""Shared fixtures for the sweep tests: a scratch working directory and tiny specs.

Every test works in its own ``tmp_path`` (the runs folder, both SQLite stores, checkpoints),
with the real Optuna RDB storage and a real local MLflow SQLite store; no mocks.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
SWEEPS = ROOT / "sweeps"

# Heartbeats for tests: a silent trial is failed after GRACE seconds (Optuna warns against
# much smaller values, optuna#5470).
HEARTBEAT = 1
GRACE = 3


def tiny_spec(
    name: str = "tiny", *, cells: int = 3, seeds: Sequence[int] = (0,), **extra: Any
) -> dict:
    """A grid spec over ``cells`` values of ``loss.contrastive.n`` on the synthetic preset."""
    spec: dict[str, Any] = {
        "name": name,
        "description": "a tiny grid for the sweep tests",
        "base": {"preset": "synthetic", "overrides": {"network.name": "nlspn"}},
        "cells": [
            {"label": "L_base", "overrides": {"loss.contrastive.enabled": False}},
            {
                "label": "n={loss.contrastive.n}",
                "grid": {"loss.contrastive.n": [30 + 10 * i for i in range(cells - 1)]},
            },
        ],
        "seeds": list(seeds),
        "objective": {"metric": "test/all/rmse"},
        "profiles": {"paper": {}, "synthetic": {"overrides": {"trainer.max_epochs": 3}}},
    }
    spec.update(extra)
    return spec


def write_spec(path: Path, spec: dict) -> Path:
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


@pytest.fixture
def workdir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """``tmp_path`` as the working directory, with no store URLs inherited from the shell."""
    monkeypatch.chdir(tmp_path)
    for var in ("COPS_STORAGE", "MLFLOW_TRACKING_URI", "COPS_RUNS_DIR"):
        monkeypatch.delenv(var, raising=False)
    yield tmp_path


@pytest.fixture(scope="session")
def mlflow_template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An empty, migrated MLflow SQLite store, made once: a fresh store runs ~70 Alembic
    migrations (15-30 s here), which every test would otherwise repeat."""
    from mlflow.tracking import MlflowClient

    path = tmp_path_factory.mktemp("mlflow") / "mlflow.db"
    MlflowClient(tracking_uri=f"sqlite:///{path}").search_experiments(max_results=1)
    return path


@pytest.fixture
def stores(workdir: Path, mlflow_template: Path) -> Path:
    """``workdir`` holding a copy of the empty MLflow store (the Optuna one is made on use)."""
    shutil.copy(mlflow_template, workdir / "mlflow.db")
    return workdir


def sweep_options(root: Path) -> dict[str, Any]:
    """Sweep.load keyword options putting every store and folder under ``root``."""
    return {
        "storage": f"sqlite:///{root / 'optuna.db'}",
        "tracking_uri": f"sqlite:///{root / 'mlflow.db'}",
        "runs_dir": root / "runs",
        "heartbeat_interval": HEARTBEAT,
        "grace_period": GRACE,
    }


def cli_args(root: Path, *, heartbeat: bool = True) -> list[str]:
    """The same options on the command line (``heartbeat=False`` for read-only commands)."""
    stores = [
        "--storage",
        f"sqlite:///{root / 'optuna.db'}",
        "--tracking-uri",
        f"sqlite:///{root / 'mlflow.db'}",
        "--runs-dir",
        str(root / "runs"),
    ]
    if not heartbeat:
        return stores
    return [*stores, "--heartbeat-interval", str(HEARTBEAT), "--grace-period", str(GRACE)]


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
