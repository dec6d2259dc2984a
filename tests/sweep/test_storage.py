"""Storage set-up: SQLite pragmas, read-only opening, the several-hosts warning, masking."""

from __future__ import annotations

import logging
import re
import sqlite3
from pathlib import Path

import optuna
import pytest

from cops._util import mask_url
from cops.errors import StorageError
from cops.sweep.storage import open_storage, register_host, set_user_attrs, storage_exists


def test_sqlite_storage_is_wal_and_read_only_opening_creates_nothing(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'sub' / 'optuna.db'}"
    assert not storage_exists(url)
    with pytest.raises(StorageError, match="no such database"):
        open_storage(url, create=False)
    assert not (tmp_path / "sub").exists()
    storage = open_storage(url, heartbeat_interval=2, grace_period=5)
    assert storage.heartbeat_interval == 2 and storage.grace_period == 5
    assert type(storage.heartbeat_stale_trial_callback).__name__ == "RequeueStale"
    optuna.create_study(study_name="s", storage=storage)
    with sqlite3.connect(tmp_path / "sub" / "optuna.db") as conn:
        assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert storage_exists(url)


def test_sqlite_shared_by_several_hosts_warns(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    url = f"sqlite:///{tmp_path / 'optuna.db'}"
    study = optuna.create_study(study_name="s", storage=open_storage(url))
    caplog.set_level(logging.WARNING, logger="cops")
    register_host(study, url)  # this host alone: fine
    assert [r for r in caplog.records if r.name.startswith("cops")] == []
    study.set_user_attr("cops:host:other-node", 1234)
    register_host(study, url)
    assert re.search("several hosts .*other-node.*postgresql", caplog.text)


def test_passwords_are_masked() -> None:
    assert mask_url("postgresql+psycopg://cops:s3cret@db:5432/optuna") == (
        "postgresql+psycopg://cops:***@db:5432/optuna"
    )
    assert mask_url("sqlite:///cops-runs/optuna.db") == "sqlite:///cops-runs/optuna.db"
    with pytest.raises(StorageError) as info:
        open_storage("redis://user:s3cret@host:6379/0")
    assert "s3cret" not in str(info.value)


def test_a_trials_result_attrs_are_one_transaction(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'optuna.db'}"
    study = optuna.create_study(study_name="s", storage=open_storage(url))
    trial = study.ask()
    attrs = {f"metric:test/all/{k}": 1.0 for k in ("rmse", "mae", "irmse", "imae")}
    set_user_attrs(study._storage, trial._trial_id, attrs)
    assert study.trials[0].user_attrs == attrs
    # A value that cannot be stored comes last: nothing of the batch is written.
    with pytest.raises(TypeError):
        set_user_attrs(study._storage, trial._trial_id, {"a": 1, "b": object()})
    assert study.trials[0].user_attrs == attrs
    with sqlite3.connect(tmp_path / "optuna.db") as db:  # no row of the failed batch
        (count,) = db.execute("SELECT count(*) FROM trial_user_attributes").fetchone()
    assert count == len(attrs)
