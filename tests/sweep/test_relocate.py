"""A runs folder that was moved or copied keeps working: its artifact locations follow it.

MLflow stores absolute ``file://`` artifact locations; a moved ``cops-runs/`` would otherwise
list no artifacts, download nothing and load no registered model. Opened by ``cops`` (any
command, ``cops-sweep ui``, ``cops.load_model``), the store is pointed at its own
``mlartifacts/`` and plain MLflow reads it from there too.
"""

from __future__ import annotations

import logging
import os
import shutil
from pathlib import Path

import mlflow
import pytest
from mlflow.tracking import MlflowClient

from cops.sweep import Sweep
from cops.sweep import tracking as tracking_module
from cops.sweep.models import CHECKPOINT_ARTIFACT, register_best, registry_name, resolve_model
from cops.sweep.tracking import open_client, relocate_artifacts
from tests.helpers.specs import sweep_options
from tests.helpers.trained import TrainedTrial
from tests.helpers.ui import copy_sqlite


def _copy(src: Path, dst: Path, *, artifacts: bool = True) -> None:
    dst.mkdir(parents=True)
    for name in ("mlflow.db", "optuna.db"):
        copy_sqlite(src / name, dst / name)
    if artifacts:
        shutil.copytree(src / "mlartifacts", dst / "mlartifacts")


def _uri(root: Path) -> str:
    return f"sqlite:///{root / 'mlflow.db'}"


def test_a_moved_runs_folder_lists_downloads_and_loads_from_its_new_place(
    trial: TrainedTrial, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    first = tmp_path / "first"
    _copy(trial.root, first)
    sweep = Sweep.load(trial.root / "fit.yaml", **sweep_options(first))
    register_best(sweep)  # a registered version, whose source is an artifact location too
    foreign = MlflowClient(_uri(first)).create_experiment(
        "by-hand", artifact_location=(tmp_path / "elsewhere").as_uri()
    )
    moved = tmp_path / "moved" / "cops-runs"
    moved.parent.mkdir()
    os.rename(first, moved)
    plain = MlflowClient(_uri(moved))  # MLflow alone, before cops has opened the store
    assert str(first) in plain.get_run(trial.run_id).info.artifact_uri
    assert plain.list_artifacts(trial.run_id, "checkpoints") == []  # what the UI showed

    with caplog.at_level(logging.INFO, logger="cops"):
        client = open_client(_uri(moved))
    (line,) = [r.getMessage() for r in caplog.records if "was moved or copied" in r.getMessage()]
    assert sweep.name in line and str(moved / "mlartifacts") in line

    root = (moved / "mlartifacts").as_uri()
    assert client.get_run(trial.run_id).info.artifact_uri.startswith(root + "/")
    listed = [a.path for a in MlflowClient(_uri(moved)).list_artifacts(trial.run_id, "checkpoints")]
    assert CHECKPOINT_ARTIFACT in listed
    got = mlflow.artifacts.download_artifacts(
        run_id=trial.run_id,
        artifact_path=CHECKPOINT_ARTIFACT,
        dst_path=str(tmp_path / "dl"),
        tracking_uri=_uri(moved),
    )
    assert Path(got).read_bytes() == trial.checkpoint.read_bytes()
    name = registry_name(sweep.name)
    version = client.get_model_version_by_alias(name, "best")  # its logged model's files
    assert client.get_model_version_download_uri(name, version.version).startswith(root + "/")
    mlflow.set_tracking_uri(_uri(moved))
    try:  # the registered model, by alias, through MLflow's own loader
        loaded = mlflow.pytorch.load_model(f"models:/{registry_name(sweep.name)}@best")
    finally:
        mlflow.set_tracking_uri(None)  # type: ignore[arg-type]
    assert sum(p.numel() for p in loaded.parameters()) > 0
    resolved = resolve_model(
        f"models:/{registry_name(sweep.name)}@best",
        tracking_uri=_uri(moved),
        cache_dir=tmp_path / "cache",
    )
    assert resolved.checkpoint.read_bytes() == trial.checkpoint.read_bytes()
    # Only the studies' experiments move; one made by hand keeps its location.
    assert client.get_experiment(foreign).artifact_location == (tmp_path / "elsewhere").as_uri()
    # Done once: a second look (another process) finds nothing to move.
    tracking_module._RELOCATED.clear()
    assert relocate_artifacts(_uri(moved)) is None


def test_a_store_copied_without_its_artifacts_keeps_pointing_at_them(
    trial: TrainedTrial, tmp_path: Path
) -> None:
    copy = tmp_path / "dbs-only"
    _copy(trial.root, copy, artifacts=False)
    before = MlflowClient(_uri(trial.root)).get_run(trial.run_id).info.artifact_uri
    assert relocate_artifacts(_uri(copy)) is None
    assert MlflowClient(_uri(copy)).get_run(trial.run_id).info.artifact_uri == before
    assert open_client(_uri(copy)).list_artifacts(trial.run_id, "checkpoints") != []


def test_a_fresh_or_missing_store_is_left_alone(tmp_path: Path) -> None:
    assert relocate_artifacts(_uri(tmp_path / "none")) is None
    assert not (tmp_path / "none").exists()
    assert relocate_artifacts("http://127.0.0.1:1") is None
