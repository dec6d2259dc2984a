"""Fixtures shared across the suite's packages: one really trained model (a sweep trial).

Under ``pytest -n 2`` (pytest-xdist, what ``make test`` runs) each test process gets its own
host registry of sweep workers (``COPS_WORKER_REGISTRY``): a worker that one process's test
starts must not change how many threads another process's worker sizes itself to.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from cops.config import TrainConfig
from cops.inference import load_checkpoint
from cops.networks import DepthNetwork
from tests.helpers.trained import TrainedTrial, trained_trial


def pytest_configure(config: pytest.Config) -> None:
    worker = os.environ.get("PYTEST_XDIST_WORKER")
    if worker and "COPS_WORKER_REGISTRY" not in os.environ:
        registry = Path(tempfile.gettempdir()) / f"cops-workers-{os.getppid()}-{worker}"
        os.environ["COPS_WORKER_REGISTRY"] = str(registry)


@pytest.fixture(scope="session")
def trial(tmp_path_factory: pytest.TempPathFactory) -> TrainedTrial:
    """The session's trained sweep trial (``tests.helpers.trained``)."""
    return trained_trial(tmp_path_factory)


@pytest.fixture(scope="session")
def model(trial: TrainedTrial) -> tuple[DepthNetwork, TrainConfig]:
    """The trial's network and config, read back from its checkpoint."""
    return load_checkpoint(trial.checkpoint)


@pytest.fixture
def no_inherited_stores(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """No store, tracking URI, runs folder or data root inherited from the environment."""
    for var in ("COPS_STORAGE", "MLFLOW_TRACKING_URI", "COPS_RUNS_DIR", "COPS_DATA_ROOT"):
        monkeypatch.delenv(var, raising=False)
    yield
