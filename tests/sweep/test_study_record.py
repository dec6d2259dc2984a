"""A study that describes itself: the record written at enqueue, ``Sweep.from_study``, and
``cops-sweep worker --study`` (or no spec at all) joining from a folder without the spec."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from cops import schema
from cops.errors import StorageError, TrackingError
from cops.sweep import Sweep, TrialContext, run_sweep, run_worker, trivial_objective
from cops.sweep.cells import UserOverrides
from cops.sweep.options import SweepOptions, recordable_uri
from cops.sweep.storage import open_storage, read_record, write_record
from tests.helpers.cli import cli_output
from tests.helpers.specs import sweep_options, tiny_spec, write_spec

COMMENTED = "# a comment the record keeps\n"


def _enqueue(stores: Path, name: str = "rec", **extra: object) -> Sweep:
    path = stores / f"{name}.yaml"
    write_spec(path, tiny_spec(name, cells=3))
    path.write_text(COMMENTED + path.read_text())
    sweep = Sweep.load(path, profile="synthetic", **sweep_options(stores), **extra)
    run_sweep(sweep, workers=0, objective="trivial", options={"seconds": 0.0})
    return sweep


def test_from_study_rebuilds_the_same_sweep_without_the_spec_file(stores: Path) -> None:
    sweep = _enqueue(stores, overrides=UserOverrides(set={"trainer.max_epochs": 2}))
    (stores / "rec.yaml").unlink()  # the record is all a worker needs
    again = Sweep.from_study(sweep.name, storage=sweep.storage_url, runs_dir=stores / "runs")
    assert again.name == sweep.name and again.name.startswith("rec@synthetic+")
    assert again.spec_hash == sweep.spec_hash and again.spec_text.startswith(COMMENTED)
    assert dict(again.user.set) == {"trainer.max_epochs": 2}
    assert (again.heartbeat_interval, again.grace_period) == (1, 3)
    assert again.options.objective == "trivial"
    assert again.tracking_uri == sweep.tracking_uri  # recorded (no secret in it)
    assert [c.cell_id for c in again.resolved_cells()] == [
        c.cell_id for c in sweep.resolved_cells()
    ]
    with pytest.raises(StorageError, match="no study 'nope'"):
        Sweep.from_study("nope", storage=sweep.storage_url)
    # A tracking URI with a token is not recorded: the worker must be given one.
    study = sweep.study()
    assert study is not None
    write_record(study, replace(sweep.record(), tracking_uri=None))
    with pytest.raises(TrackingError, match="did not record its tracking URI"):
        Sweep.from_study(sweep.name, storage=sweep.storage_url)
    given = Sweep.from_study(sweep.name, storage=sweep.storage_url, tracking_uri="sqlite:///x.db")
    assert given.tracking_uri == "sqlite:///x.db"


def test_the_record_never_holds_a_password() -> None:
    assert recordable_uri("http://admin:s3cret@mlflow:5000") == "http://admin@mlflow:5000"
    assert recordable_uri("postgresql+psycopg://cops:pw@db:5432/mlflow") == (
        "postgresql+psycopg://cops@db:5432/mlflow"
    )
    assert recordable_uri("https://mlflow.example/?token=abc") is None
    assert recordable_uri("sqlite:////runs/mlflow.db") == "sqlite:////runs/mlflow.db"


def test_worker_study_joins_from_an_empty_folder(
    stores: Path,
    tmp_path_factory: pytest.TempPathFactory,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    sweep = _enqueue(stores)
    elsewhere = tmp_path_factory.mktemp("elsewhere")
    monkeypatch.chdir(elsewhere)
    code, out, err = cli_output(
        ["worker", "--study", sweep.name, "--storage", sweep.storage_url], capsys
    )
    assert code == 0, err
    assert "worker done: 3 trial(s), 3 complete" in out
    assert sweep.status()["COMPLETE"] == 3
    assert not list(elsewhere.iterdir()) or {p.name for p in elsewhere.iterdir()} == {"cops-runs"}
    # status by name, from the same folder
    code, out, err = cli_output(
        ["status", "--study", sweep.name, "--storage", sweep.storage_url], capsys
    )
    assert code == 0 and "3/3 done" in out, out + err


def test_a_worker_without_spec_or_study_picks_the_only_unfinished_study(
    stores: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    first = _enqueue(stores, "one")
    store = ["--storage", first.storage_url, "--runs-dir", str(stores / "runs")]
    code, out, err = cli_output(["worker", *store], capsys)
    assert code == 0 and "3 complete" in out, err
    # Finished now; two more studies wait: the worker lists them and exits 2.
    _enqueue(stores, "two")
    _enqueue(stores, "three")
    code, out, err = cli_output(["worker", *store], capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert lines[0].startswith("error: 2 unfinished studies in ") and "--study" in lines[0], err
    assert {line.split()[0] for line in lines[1:]} == {"three@synthetic", "two@synthetic"}, err
    # A --profile or --set beside --study: the study already records them.
    code, _, err = cli_output(
        ["worker", "--study", "two@synthetic", "--set", "x=1", *store], capsys
    )
    assert code == 2 and "--set: a study records its profile" in err, err
    # A spec naming another study than --study.
    code, _, err = cli_output(
        [
            "worker",
            str(stores / "two.yaml"),
            "--profile",
            "synthetic",
            "--study",
            "three@synthetic",
            *store,
        ],
        capsys,
    )
    assert code == 2 and "is not the study of" in err, err


def test_relative_paths_resolve_against_the_folder_the_sweep_was_enqueued_from(
    stores: Path, tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch
) -> None:
    spec = tiny_spec("rel", cells=2)
    spec["base"]["overrides"]["data.root"] = "data/MS2"  # relative, as users write it
    path = write_spec(stores / "rel.yaml", spec)
    sweep = Sweep.load(path, profile="synthetic", **sweep_options(stores))
    run_sweep(sweep, workers=0, objective="trivial")
    storage = open_storage(sweep.storage_url)
    record = read_record(storage, sweep.name)
    assert record is not None and record.workdir == str(stores.resolve())

    seen: list[Path] = []

    def objective(ctx: TrialContext) -> dict[str, float]:
        seen.append(ctx.config.data.root)
        return trivial_objective(ctx)

    monkeypatch.chdir(tmp_path_factory.mktemp("other-host"))
    joined = Sweep.from_study(sweep.name, storage=sweep.storage_url, runs_dir=stores / "runs")
    run_worker(joined, objective=objective)
    assert seen == [stores.resolve() / "data/MS2"] * 2
    # The cells' identity is unchanged: the trials are the ones enqueued, COMPLETE.
    assert sweep.status()["COMPLETE"] == 2


def test_the_options_have_one_default_each() -> None:
    from cops.cli._options import _declared

    declared = _declared()
    for name in SweepOptions.names():
        if name != "overrides":
            assert name in declared, name
    assert {"data_root", "sets"} <= set(declared)
    assert "(default: 30)" in declared["heartbeat_interval"][1].help
    assert schema.ATTR_SLURM_JOB in schema.OUTCOME_ATTRS
