"""A worker in this process against real SQLite stores: outcomes, MLflow records, queries."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path

import optuna
import pytest
from mlflow.tracking import MlflowClient
from optuna_dashboard import get_note, save_note

from cops import schema
from cops.sweep import Sweep, TrialContext, list_studies, run_sweep, run_worker, trivial_objective
from tests.helpers.specs import sweep_options, tiny_spec, write_spec


def _runs(root: Path, study: str) -> list:
    client = MlflowClient(tracking_uri=f"sqlite:///{root / 'mlflow.db'}")
    exp = client.get_experiment_by_name(study)
    assert exp is not None
    return client.search_runs([exp.experiment_id], max_results=1000)


def test_exception_fails_the_trial_and_the_worker_goes_on(stores: Path) -> None:
    path = write_spec(stores / "s.yaml", tiny_spec(cells=4))
    sweep = Sweep.load(path, profile="synthetic", **sweep_options(stores))
    assert run_sweep(sweep, workers=0).enqueued.added == 4

    def flaky(ctx: TrialContext) -> Mapping[str, float]:
        if ctx.label == "n=40":
            raise RuntimeError("loss is nan at step 3")
        return trivial_objective(ctx)

    report = run_worker(sweep, objective=flaky)
    assert sorted(o.state for o in report.outcomes) == ["COMPLETE", "COMPLETE", "COMPLETE", "FAIL"]
    assert sweep.status() == {"COMPLETE": 3, "FAIL": 1, "PRUNED": 0, "RUNNING": 0, "WAITING": 0}
    frame = sweep.results()
    failed = frame[frame[schema.COL_STATE] == "FAIL"].iloc[0]
    assert failed[schema.COL_LABEL] == "n=40"
    assert failed[schema.COL_ERROR] == "RuntimeError: loss is nan at step 3"
    done = frame[frame[schema.COL_STATE] == "COMPLETE"]
    assert done["test/all/rmse"].notna().all() and done[schema.COL_ERROR].isna().all()
    assert list(frame["loss.contrastive.n"]) == [60, 30, 40, 50]  # a varying config column
    study = sweep.study()
    assert study is not None
    for t in study.get_trials():  # every attr a trial carries is a documented one
        prefixes = (schema.ATTR_METRIC_PREFIX, schema.ATTR_AXIS_PREFIX)
        unknown = {k for k in t.user_attrs if not k.startswith(prefixes)}
        assert unknown <= set(schema.TRIAL_ATTRS), unknown
        assert {"run_id", "worker", "cell", "seed"} <= set(t.user_attrs)
        # each final metric is one scalar attr, no JSON blob
        if t.state == optuna.trial.TrialState.COMPLETE:
            assert isinstance(t.user_attrs["metric:test/all/rmse"], float)
            assert schema.ATTR_METRICS not in t.user_attrs

    runs = {r.info.run_id: r for r in _runs(stores, sweep.name)}
    parent = [r for r in runs.values() if r.data.tags[schema.TAG_ROLE] == "study"]
    assert len(parent) == 1
    children = [r for r in runs.values() if r.data.tags[schema.TAG_ROLE] == "trial"]
    assert len(children) == 4
    assert {r.data.tags["mlflow.parentRunId"] for r in children} == {parent[0].info.run_id}
    bad = runs[failed[schema.COL_RUN_ID]]
    assert bad.info.status == "FAILED"
    assert bad.data.tags[schema.TAG_STATE] == "FAIL"
    assert bad.data.tags["cops.error"] == "RuntimeError: loss is nan at step 3"
    client = MlflowClient(tracking_uri=sweep.tracking_uri)
    trace = Path(client.download_artifacts(bad.info.run_id, "error.txt", str(stores)))
    assert "loss is nan at step 3" in trace.read_text() and "Traceback" in trace.read_text()
    good = runs[done.iloc[0][schema.COL_RUN_ID]]
    assert good.info.status == "FINISHED" and good.data.tags[schema.TAG_STATE] == "COMPLETE"
    assert good.data.metrics["test/all/rmse"] == pytest.approx(done.iloc[0]["test/all/rmse"])
    assert good.data.params["loss.contrastive.n"] == str(done.iloc[0]["loss.contrastive.n"])
    assert good.data.params["trainer.max_epochs"] == "3"  # the profile's override
    for tag in (schema.TAG_CELL, schema.TAG_LABEL, schema.TAG_SEED, schema.TAG_TRIAL):
        assert tag in good.data.tags
    assert good.data.tags[schema.TAG_CELL] == done.iloc[0][schema.COL_CELL]
    artifacts = {a.path for a in client.list_artifacts(good.info.run_id)}
    assert "config.yaml" in artifacts
    assert not (stores / "mlruns").exists()

    # Re-running does only what is missing: the failed cell waits for --retry-failed.
    again = run_sweep(sweep, workers=0)
    assert (again.enqueued.added, again.enqueued.failed_left) == (0, 1)
    retried = run_sweep(sweep, workers=0, retry_failed=True)
    assert retried.enqueued.retried == 1
    assert [o.state for o in run_worker(sweep, objective=trivial_objective).outcomes] == [
        "COMPLETE"
    ]
    progress = sweep.progress()
    assert (progress.done, progress.expected, progress.failed) == (4, 4, 0)
    best = sweep.best()
    assert best is not None
    assert best["test/all/rmse"] == sweep.results()["test/all/rmse"].min()


def test_pruned_trials_are_pruned_not_failed(stores: Path) -> None:
    spec = tiny_spec(
        mode="search",
        seeds=[0],
        objective={"metric": "val/rmse"},
        search={
            "sampler": {"name": "random", "seed": 3},
            "space": {"loss.contrastive.n": {"type": "int", "low": 10, "high": 200}},
            "n_trials": 8,
            "pruner": {"name": "median", "n_startup_trials": 1, "n_warmup_steps": 0},
        },
    )
    spec.pop("cells")
    sweep = Sweep.load(write_spec(stores / "search.yaml", spec), **sweep_options(stores))
    assert sweep.monitor == "val/rmse"
    assert run_sweep(sweep, workers=0).enqueued.added == 8
    report = run_worker(sweep, objective=trivial_objective)
    states = [o.state for o in report.outcomes]
    assert len(states) == 8 and "PRUNED" in states and "FAIL" not in states
    study = sweep.study()
    assert study is not None
    pruned = [t for t in study.trials if t.state == optuna.trial.TrialState.PRUNED]
    for t in pruned:
        assert t.intermediate_values  # judged on the epochs it reported
        assert t.user_attrs["pruned"].startswith("pruned after epoch")
    # A finished trial (COMPLETE or PRUNED) is never resumed: its local last.ckpt is gone.
    for t in study.trials:
        folder = sweep.ckpt_dir(t.user_attrs["cell"], t.user_attrs["seed"])
        assert folder.is_dir() and not (folder / "last.ckpt").exists(), t.number
    runs = {r.info.run_id: r for r in _runs(stores, sweep.name)}
    for t in pruned:
        run = runs[t.user_attrs["run_id"]]
        assert run.info.status == "FINISHED"
        assert run.data.tags[schema.TAG_STATE] == "PRUNED"
    # Each trial drew its point; the cells of a search are the points, in trial order.
    refs = sweep.cells()
    assert len(refs) == len({t.user_attrs["cell"] for t in study.trials})
    assert all(ref.overrides.keys() == {"loss.contrastive.n"} for ref in refs)
    assert run_sweep(sweep, workers=0).enqueued.added == 0  # the budget is spent


def test_queries_on_a_finished_sweep(stores: Path) -> None:
    path = write_spec(stores / "s.yaml", tiny_spec(cells=3, seeds=[0, 1]))
    sweep = Sweep.load(path, profile="synthetic", **sweep_options(stores))
    run_sweep(sweep, workers=0)
    run_worker(sweep, objective=trivial_objective)
    frame = sweep.results()
    assert list(frame.columns[: len(schema.COLUMNS)]) == list(schema.COLUMNS)
    assert len(frame) == 6 and set(frame[schema.COL_SEED]) == {0, 1}
    assert {"test/day/rmse", "test/night/mae", "test/rain/irmse", "test/all/imae"} <= set(frame)
    refs = sweep.cells()
    assert [r.label for r in refs] == ["L_base", "n=30", "n=40"]
    assert refs[1].config["loss.contrastive.n"] == 30
    study = sweep.study()
    assert study is not None
    attrs = study.user_attrs
    assert attrs["spec_hash"] == sweep.spec_hash
    note = get_note(study)  # the cells are in the study's note (optuna-dashboard), not attrs
    assert all(f"| {r.label} | `{r.cell_id}` |" in note for r in refs)
    (info,) = list_studies(sweep.storage_url)
    assert info.name == "tiny@synthetic" and info.counts["COMPLETE"] == 6
    # A trial is reproducible from its params: the same overrides give the same cell.
    t = study.trials[2]
    params = dict(t.user_attrs["params"])
    seed = params.pop("seed")
    from cops.sweep.cells import cell_id, resolve_overrides

    _, _, cfg = resolve_overrides(sweep.spec, "synthetic", params, source="t")
    assert cell_id(cfg) == t.user_attrs["cell"] and seed == t.user_attrs["seed"]

    # A changed base makes new cells; the old trials become stale, never mixed in.
    changed = tiny_spec(cells=3, seeds=[0, 1])
    changed["base"]["overrides"]["optim.lr"] = 5e-4
    write_spec(path, changed)
    moved = Sweep.load(path, profile="synthetic", **sweep_options(stores))
    assert run_sweep(moved, workers=0).enqueued.added == 6
    frame = moved.results()
    assert frame[schema.COL_STALE].sum() == 6
    assert moved.progress().done == 0


def test_an_unchanged_study_note_is_left_alone_without_loading_the_dashboard(
    stores: Path,
) -> None:
    spec = write_spec(stores / "tiny.yaml", tiny_spec())
    sweep = Sweep.load(spec, **sweep_options(stores))
    study = sweep.study(create=True)
    assert study is not None and "A grid of 3 cells" in get_note(study)
    # Another process opening the study (a worker, `status`) finds cops's note unchanged:
    # nothing is written and optuna-dashboard (2 s of imports, scikit-learn) is not loaded.
    code = (
        "import sys; from pathlib import Path; from cops.sweep import Sweep;"
        "from tests.helpers.specs import sweep_options;"
        f"s = Sweep.load({str(spec)!r}, **sweep_options(Path({str(stores)!r})));"
        "s.study(create=True); print('optuna_dashboard' in sys.modules)"
    )
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=root, check=True
    )
    assert out.stdout.strip() == "False", out.stderr[-2000:]
    # A note the user edited in the dashboard stays until cops's own text for it changes.
    save_note(study, "my reading of this grid")
    again = sweep.study(create=True)
    assert again is not None and get_note(again) == "my reading of this grid"
